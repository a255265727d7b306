#!/usr/bin/env python3
"""Where the early stop loses the peak, and which guard keeps it (issue 15).

Runs uplift tests to the paper's 8 d with a fine F(t) series (`dem run --out`), then
replays stop rules on each series: the trajectory of an early-stopped test is the same as
the full run's up to its stop (the engine is deterministic), so the F0 a rule would have
reported is the largest drag of the series up to where the rule fires. Rules:

  unguarded   stop 1 d past the largest drag so far
  time        ... and not before 2 (t_w + tau)                (the service's guard today)
  time+D      ... and not before the plate has risen D d      (a displacement guard)
  after A d   stop A d (2, 3) past the largest drag, with the 2.5 d guard

Prints one JSON line per run (cached in --cache, rerun only what is missing) and then a
table per v_inf: F0 lost against the full run (mean, worst) and steps against the full run.

    DEM=target/release/dem python3 bench/peak-guard-study.py --cache data/peak-guard
"""
import argparse
import itertools
import json
import math
import os
import subprocess
import sys

SYSTEMS = {
    "B=10 H/B=1": {"plate_width": 10, "depth_ratio": 1},
    "B=10 H/B=3": {"plate_width": 10, "depth_ratio": 3},
    "B=20 H/B=1 E=1e3": {"plate_width": 20, "depth_ratio": 1, "youngs_modulus": 1000.0},
    "B=20 H/B=1": {"plate_width": 20, "depth_ratio": 1},
}
GUARDS_D = [1.5, 2.0, 2.5, 3.0, 4.0]
AFTER = 1.0  # stop_after_peak [d]
GUARD_FACTOR = 2.0  # dem::scene::PEAK_GUARD_FACTOR


def displacement(v, tau, t):
    """delta_y(t) = v_inf (t - tau (1 - exp(-t/tau))) [d], t in t_g."""
    return v * (t - tau * (1.0 - math.exp(-t / tau)))


def replay(series, not_before, after=AFTER):
    """F0 and the stop index of the early stop `after` d past the peak, not before
    `not_before` [t_g]."""
    t, y, f = series["t"], series["delta_y"], series["f"]
    best, best_y = -math.inf, 0.0
    for i in range(len(t)):
        if f[i] > best:
            best, best_y = f[i], y[i]
        if y[i] - best_y >= after and t[i] >= not_before:
            return best, i
    return best, len(t) - 1


def run_one(dem, cache, name, sys_scene, v, tau, seed):
    key = f"{name}|{v}|{tau}|{seed}".replace(" ", "").replace("/", "_").replace("|", "_")
    path = os.path.join(cache, key + ".json")
    if os.path.exists(path):
        with open(path) as fh:
            return json.load(fh)
    scene = dict(sys_scene, v_inf=v, tau=tau, seed=seed, stop_displacement=8.0,
                 sample_interval=0.005)
    pkey = f"{name}|{seed}".replace(" ", "").replace("/", "_").replace("|", "_")
    packing = os.path.join(cache, "packing-" + pkey + ".bin")
    scene_file = os.path.join(cache, key + ".scene.json")
    with open(scene_file, "w") as fh:
        json.dump(scene, fh)
    if not os.path.exists(packing):
        subprocess.run([dem, "prepare", scene_file, "--out", packing, "--threads", "1",
                        "--quiet"], check=True)
    out = os.path.join(cache, key + ".full.json")
    subprocess.run([dem, "run", scene_file, "--packing", packing, "--out", out,
                    "--threads", "1", "--quiet"], check=True, stdout=subprocess.DEVNULL)
    with open(out) as fh:
        res = json.load(fh)
    os.remove(out)
    series = res["series"]
    t_w = res["t_w"]
    row = {"system": name, "v_inf": v, "tau": tau, "seed": seed, "f0_full": res["f0"],
           "t_peak": res["t_peak"], "y_peak": res["delta_y_peak"],
           "t_w": t_w, "h": sys_scene["plate_width"] * sys_scene["depth_ratio"],
           "samples": len(series["t"]), "f_s": res["f_s"]}
    n = len(series["t"])
    time_guard = GUARD_FACTOR * (t_w + tau)
    rules = {"unguarded": 0.0, "time": time_guard}
    for d in GUARDS_D:
        # delta_y is prescribed: the time at which the plate has risen d.
        rules[f"time+{d}"] = max(time_guard, next(
            (series["t"][i] for i in range(n) if series["delta_y"][i] >= d), math.inf))
    row["rules"] = {}
    for rule, nb in rules.items():
        f0, i = replay(series, nb)
        row["rules"][rule] = {"f0": f0, "cost": series["t"][i] / series["t"][-1]}
    # A longer wait past the peak, with the 2.5 d guard.
    for after in (2.0, 3.0):
        f0, i = replay(series, rules["time+2.5"], after)
        row["rules"][f"after {after:g} d, time+2.5"] = {
            "f0": f0, "cost": series["t"][i] / series["t"][-1]}
    row["f0_series"] = max(series["f"])
    with open(path, "w") as fh:
        json.dump(row, fh)
    os.remove(scene_file)
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cache", default="data/peak-guard")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--v", default="0.2,0.5,1.0")
    ap.add_argument("--tau", default="0.01,0.3,3.0")
    ap.add_argument("--systems", default=",".join(SYSTEMS))
    args = ap.parse_args()
    dem = os.environ.get("DEM", "target/release/dem")
    os.makedirs(args.cache, exist_ok=True)
    vs = [float(x) for x in args.v.split(",")]
    taus = [float(x) for x in args.tau.split(",")]
    names = args.systems.split(",")
    rows = []
    jobs = list(itertools.product(names, vs, taus, range(1, args.seeds + 1)))
    for k, (name, v, tau, seed) in enumerate(jobs):
        row = run_one(dem, args.cache, name, SYSTEMS[name], v, tau, seed)
        rows.append(row)
        print(f"[{k + 1}/{len(jobs)}] {name} v={v} tau={tau} seed={seed}: "
              f"F0 {row['f0_full']:.0f} at delta_y {row['y_peak']:.2f} d; " +
              ", ".join(f"{r} {100 * (x['f0'] / row['f0_series'] - 1):+.1f} %"
                        for r, x in row["rules"].items()), file=sys.stderr, flush=True)
    rules = list(rows[0]["rules"])
    print("| system | v_inf | runs | delta_y at the full run's peak [d] (min-max) | " +
          " | ".join(f"{r}: F0 lost mean / worst, steps" for r in rules) + " |")
    print("|---" * (4 + len(rules)) + "|")
    for name in names:
        for v in vs:
            sel = [r for r in rows if r["system"] == name and r["v_inf"] == v]
            if not sel:
                continue
            cells = []
            for rule in rules:
                loss = [100 * (r["rules"][rule]["f0"] / r["f0_series"] - 1) for r in sel]
                cost = [r["rules"][rule]["cost"] for r in sel]
                cells.append(f"{sum(loss) / len(loss):+.1f} % / {min(loss):+.1f} %, "
                             f"{100 * sum(cost) / len(cost):.0f} %")
            ys = [r["y_peak"] for r in sel]
            print(f"| {name} | {v} | {len(sel)} | {min(ys):.2f}-{max(ys):.2f} | " +
                  " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
