#!/usr/bin/env python3
"""What the Table 1 sweep run through the service measured (see docs/table1.md).

Usage: bench/table1-run-analysis.py URL A_ID FULL_ID UNGUARDED_ID
  A_ID          the Table 1 sweep with requires [f0, t_peak] (derived early stop + guard, no series)
  FULL_ID       the same tests at the paper's settings (to 8 d, series), a paired subset
  UNGUARDED_ID  the same tests with an early stop 1 d past the peak and no guard, a paired subset
Reads everything through GET /api/sweeps/{id} and POST /api/sql (read-only).
"""
import json
import math
import statistics
import sys
import urllib.request


def call(url, path, body=None):
    req = urllib.request.Request(url + path, data=None if body is None else json.dumps(body).encode(),
                                 headers={"content-type": "application/json"})
    with urllib.request.urlopen(req) as r:
        return json.load(r)


def sql(url, q):
    a = call(url, "/api/sql", {"sql": q})
    return [dict(zip(a["columns"], r)) for r in a["rows"]]


def runs(url, sid):
    return sql(url, f"""SELECT r.run_id, r.v_inf, r.tau, r.seed, r.f0, r.t_peak, r.steps, r.grains, r.dt,
                               r.series_len, r.f_post, r.stop_reason, j.core_seconds, j.wall_seconds,
                               j.est_grain_steps, j.grain_steps
                        FROM runs r JOIN jobs j ON j.id = r.run_id WHERE r.sweep_id = '{sid}'""")


def main():
    url, a_id, full_id, ung_id = sys.argv[1].rstrip("/"), sys.argv[2], sys.argv[3], sys.argv[4]
    for sid in (a_id, full_id, ung_id):
        d = call(url, f"/api/sweeps/{sid}")
        a, e = d["actual"], d.get("estimate") or {}
        wall = ((d["finished_ms"] or 0) - d["created_ms"]) / 1000 if d["finished_ms"] else None
        print(f"## {d['name']}\n")
        print(f"- state {d['progress']['state']}, uplift {d['progress']['uplift']}, packings done {d['progress']['packing']['done']}")
        print(f"- predicted at submission: {d['core_seconds']:.1f} core-s ({e.get('rate_source')} rate "
              f"{e.get('grain_steps_per_core_second', 0):.3g}), {d['grain_steps']:.3g} grain-steps")
        print(f"- actual: {a['core_seconds']:.1f} core-s (packing {a['packing_core_seconds']:.1f}, uplift "
              f"{a['uplift_core_seconds']:.1f}) over {a['measured_jobs']} measured jobs; grain-steps "
              f"{a['grain_steps']:.3g} against {a['predicted_grain_steps']:.3g} predicted for them; "
              f"dem wall {a['wall_seconds']:.0f} s summed; ratio {a['ratio']}")
        if wall:
            print(f"- wall time submission to end: {wall:.0f} s")
        print()
    A, F, U = runs(url, a_id), runs(url, full_id), runs(url, ung_id)
    key = lambda r: (r["v_inf"], r["tau"], r["seed"])
    fa = {key(r): r for r in A}
    # Rates measured per band.
    print("## Rates measured (all jobs)\n")
    for r in sql(url, """SELECT kind, COUNT(*) AS n, TOTAL(grain_steps) / TOTAL(core_seconds) AS rate,
                               TOTAL(est_grain_steps) / TOTAL(core_seconds) AS est_rate,
                               TOTAL(core_seconds) / TOTAL(wall_seconds) AS cpu_share
                        FROM jobs WHERE core_seconds > 0 GROUP BY kind"""):
        print(f"- {r['kind']}: {r['n']} jobs, {r['rate']:.3g} grain-steps per core-second "
              f"({r['est_rate']:.3g} estimated grain-steps per core-second); CPU/wall {r['cpu_share']:.2f}")
    print()
    # Savings of the early stop: steps of A against the steps to 8 d (exact: duration / dt).
    full_steps = {key(r): r["steps"] for r in F}
    print("## Savings per derived setting\n")
    gs_a = sum(r["steps"] * r["grains"] for r in A)
    # Steps to 8 d of every A test: ceil(time to 8 d / dt).
    def t8(v, tau):
        lo, hi = 0.0, 8.0 / v + tau
        for _ in range(200):
            m = 0.5 * (lo + hi)
            if v * (m + tau * math.expm1(-m / tau)) < 8.0:
                lo = m
            else:
                hi = m
        return hi
    gs_full = sum(math.ceil(t8(r["v_inf"], r["tau"]) / r["dt"]) * r["grains"] for r in A)
    print(f"- early stop with guard (all {len(A)} tests of A): {gs_a:.3g} grain-steps against {gs_full:.3g} "
          f"to 8 d: {100 * (gs_a / gs_full - 1):+.1f} %")
    pairs = [(fa[key(r)], r) for r in F if key(r) in fa]
    if pairs:
        check = [abs(f["steps"] - math.ceil(t8(f["v_inf"], f["tau"]) / f["dt"])) for _, f in pairs]
        print(f"  (steps to 8 d from duration/dt agree with the full runs' steps within {max(check)} steps on {len(pairs)} pairs)")
        ga = sum(a["steps"] * a["grains"] for a, _ in pairs)
        gf = sum(f["steps"] * f["grains"] for _, f in pairs)
        ca = sum(a["core_seconds"] for a, _ in pairs)
        cf = sum(f["core_seconds"] for _, f in pairs)
        print(f"- paired with the full runs ({len(pairs)} tests, seed 1, v_inf >= 0.5): grain-steps {100 * (ga / gf - 1):+.1f} %, "
              f"core-seconds {ca:.1f} against {cf:.1f} ({100 * (ca / cf - 1):+.1f} %)")
        dev = [a["f0"] / f["f0"] - 1 for a, f in pairs]
        same = sum(1 for a, f in pairs if a["f0"] == f["f0"])
        print(f"  F0 early / full - 1: mean {100 * statistics.mean(dev):+.2f} %, min {100 * min(dev):+.2f} %, "
              f"{same} of {len(pairs)} identical (same trajectory up to the stop)")
        tp = [a["t_peak"] == f["t_peak"] for a, f in pairs]
        print(f"  t_peak identical in {sum(tp)} of {len(pairs)}")
        sb = sum(f["series_len"] for _, f in pairs) * 12
        print(f"- no series: the full runs stored {sb / 1e3:.0f} kB of series for {len(pairs)} tests "
              f"({sb / len(pairs) / 1e3:.1f} kB a test); the f0 runs none. dem wall per grain-step: "
              f"full {sum(f['wall_seconds'] for _, f in pairs) / gf * 1e9:.1f} ns, early {sum(a['wall_seconds'] for a, _ in pairs) / ga * 1e9:.1f} ns")
    upairs = [(fa[key(r)], r) for r in U if key(r) in fa]
    if upairs:
        ga = sum(a["steps"] * a["grains"] for a, _ in upairs)
        gu = sum(u["steps"] * u["grains"] for _, u in upairs)
        print(f"- the guard (paired with the unguarded stop, {len(upairs)} tests): grain-steps {100 * (ga / gu - 1):+.1f} %")
        lost = [(a, u) for a, u in upairs if u["f0"] < a["f0"]]
        print(f"  unguarded F0 below the guarded one in {len(lost)} of {len(upairs)} tests"
              + (": " + "; ".join(f"v {a['v_inf']} tau {a['tau']}: {u['f0']:.1f} vs {a['f0']:.1f} (t_peak {u['t_peak']:.3f} vs {a['t_peak']:.3f})" for a, u in lost[:8]) if lost else ""))
        fulls = {key(r): r for r in F}
        both = [(a, u, fulls[key(a)]) for a, u in upairs if key(a) in fulls]
        if both:
            da = [a["f0"] / f["f0"] - 1 for a, u, f in both]
            du = [u["f0"] / f["f0"] - 1 for a, u, f in both]
            print(f"  against the full runs ({len(both)}): guarded mean {100 * statistics.mean(da):+.2f} % (min {100 * min(da):+.2f} %), "
                  f"unguarded mean {100 * statistics.mean(du):+.2f} % (min {100 * min(du):+.2f} %)")


if __name__ == "__main__":
    main()
