#!/usr/bin/env python3
"""Table 1 of the paper costed by the service's own estimate, three ways.

Usage: bench/table1-estimate.py URL [TABLE1.json]   (URL of a running `server`)

Posts each of Table 1's sweeps to POST /api/sweeps/estimate (nothing is stored):
  paper    as the paper runs them (every output, every test to 8 d, 5 realisations);
  f0       with `requires: ["f0", "t_peak"]`, the outputs of Table 1's fits and Fig. 12;
  outputs  the paper's outputs: `f0`, `t_peak` everywhere, and `f_post` kept only where the
           paper plots it (Fig. 10: B = 20 d, H/B = 1, E = 1e4, e_r = 0.5, tau = 0.1 and 4,
           run as a second sweep over those taus with requires [f0, t_peak, f_post]);
  draft    with `preset: "draft"` (dt_fraction 1/10, early stop, 3 realisations).
Prints one markdown row per sweep and way, then the totals, with the rate each used.
"""
import json
import sys
import urllib.request


def estimate(url, definition):
    req = urllib.request.Request(
        url + "/api/sweeps/estimate",
        data=json.dumps(definition).encode(),
        headers={"content-type": "application/json"},
    )
    with urllib.request.urlopen(req) as r:
        return json.load(r)


def fig10(sweep):
    """The Fig. 10 part of the B = 20 d, H/B = 1, E = 1e4 sweep, or None."""
    s = sweep["scene"]
    if s.get("plate_width") == 20 and s.get("depth_ratio") == 1 and s.get("youngs_modulus") == 1e4:
        d = json.loads(json.dumps(sweep))
        d["name"] += " (Fig. 10: F_post)"
        d["grid"]["tau"] = [0.1, 4.0]
        d["grid"].pop("restitution", None)
        d["requires"] = ["f0", "t_peak", "f_post"]
        return d
    return None


def main():
    url = sys.argv[1].rstrip("/")
    path = sys.argv[2] if len(sys.argv) > 2 else "/work/shared/examples/paper-table1.json"
    sweeps = json.load(open(path))["sweeps"]
    ways = {"paper": [], "f0": [], "outputs": [], "draft": []}
    print("| sweep | way | tests | grain-steps | core-h | uplift core-h | packing core-h | rate source | settings |")
    print("|---|---|---|---|---|---|---|---|---|")
    for s in sweeps:
        variants = {
            "paper": [s],
            "f0": [dict(s, requires=["f0", "t_peak"])],
            "outputs": [dict(s, requires=["f0", "t_peak"])] + ([fig10(s)] if fig10(s) else []),
            "draft": [dict({k: v for k, v in s.items() if k != "realizations"}, preset="draft")],
        }
        for way, defs in variants.items():
            tests = gs = cs = ucs = pcs = 0.0
            src = set()
            settings = []
            for d in defs:
                e = estimate(url, d)
                tests += e["new_uplift_tests"]
                gs += e["grain_steps"]
                cs += e["core_seconds"]
                ucs += e["uplift_core_seconds"]
                pcs += e["packing_core_seconds"]
                src.add(e["rate_source"])
                settings += [x["summary"].split(":")[0] + (" (" + x["saves"] + ")" if x.get("saves") else "")
                             for x in e["settings"] if x["source"] != "explicit"]
            ways[way].append((tests, gs, cs, ucs, pcs))
            print(f"| {s['name'].replace('paper table 1: ', '')} | {way} | {tests:.0f} | {gs:.3g} | "
                  f"{cs / 3600:.2f} | {ucs / 3600:.2f} | {pcs / 3600:.2f} | {'/'.join(sorted(src))} | "
                  f"{'; '.join(dict.fromkeys(settings))} |")
    print()
    print("| way | tests | grain-steps | core-h | uplift core-h | packing core-h |")
    print("|---|---|---|---|---|---|")
    for way, rows in ways.items():
        t = [sum(r[i] for r in rows) for i in range(5)]
        print(f"| {way} | {t[0]:.0f} | {t[1]:.3g} | {t[2] / 3600:.2f} | {t[3] / 3600:.2f} | {t[4] / 3600:.2f} |")


if __name__ == "__main__":
    main()
