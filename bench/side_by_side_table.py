#!/usr/bin/env python3
"""The table of bench/run-side-by-side.sh from its results TSV (one row per case, thread count
and repeat): ranges (min-max) over the repeats, ratios taken per repeat (LAMMPS and ours run
one after the other, so each ratio pairs two runs of the same minutes).

Usage: side_by_side_table.py RESULTS.tsv TAG

Row columns: kind (static|uplift), size (small|large|bB-hH), threads, our grains, our rate
(static, grain-steps/s) or wall (uplift, s), LAMMPS grains, LAMMPS rate or Loop time, our peak
RSS [kB], LAMMPS peak RSS [kB], our steps, LAMMPS steps, F0 ours, F0 LAMMPS, F_post ours,
F_post LAMMPS (the last six "-" for static rows), repeat.
"""
import sys
from collections import defaultdict


def rng(xs, fmt):
    lo, hi = fmt.format(min(xs)), fmt.format(max(xs))
    return lo if lo == hi else f"{lo}-{hi}"


def main(path, tag):
    rows = [l.rstrip("\n").split("\t") for l in open(path) if l.strip()]
    reps = len({r[15] for r in rows})
    runs = defaultdict(list)  # (kind, size, T) -> per-repeat dicts, in first-seen order
    for r in rows:
        kind, size, t = r[0], r[1], int(r[2])
        d = dict(on=int(r[3]), ln=int(r[5]), okb=float(r[7]), lkb=float(r[8]))
        if kind == "static":
            d.update(orate=float(r[4]), lrate=float(r[6]))
        else:
            ow, lw, os_, ls_ = float(r[4]), float(r[6]), int(r[9]), int(r[10])
            d.update(ow=ow, lw=lw, os=os_, ls=ls_, orate=d["on"] * os_ / ow,
                     lrate=d["ln"] * ls_ / lw, of0=float(r[11]), lf0=float(r[12]),
                     ofp=r[13], lfp=r[14])
        runs[(kind, size, t)].append(d)

    print(f"\nside by side ({tag}; ours = dem, LAMMPS = Debian lmp, GRANULAR gran/hooke/history;"
          f" this machine; {reps} repeat(s): ranges min-max, ratios per repeat)")
    print(f"{'case':<40} {'ours':>21} {'LAMMPS':>21} {'ratio':>12}")
    for (kind, size, t), ds in runs.items():
        on, ln = ds[0]["on"], ds[0]["ln"]
        if kind == "uplift":
            case = f"uplift {size} wall ({on}/{ln} gr), {t} thr"
            print(f"{case:<40} {rng([d['ow'] for d in ds], '{:.2f}'):>19} s"
                  f" {rng([d['lw'] for d in ds], '{:.2f}'):>19} s"
                  f" {rng([d['lw'] / d['ow'] for d in ds], '{:.2f}'):>11}x")
            case = f"  grain-steps/s, {t} thr"
        else:
            case = f"static {size} ({on}/{ln} gr), {t} thr"
        print(f"{case:<40} {rng([d['orate'] for d in ds], '{:.2e}'):>17} g/s"
              f" {rng([d['lrate'] for d in ds], '{:.2e}'):>17} g/s"
              f" {rng([d['orate'] / d['lrate'] for d in ds], '{:.2f}'):>11}x")
    print("ratio = ours speed / LAMMPS speed (rates: grain-steps/s; uplift wall: LAMMPS wall / our"
          " wall); per core = the 1-thread row")

    ts = sorted({k[2] for k in runs})
    if len(ts) > 1 and 1 in ts:
        print("\nthread scaling (rate at T / rate at 1, per repeat)")
        for (kind, size, t), ds in runs.items():
            if t == 1 or (kind, size, 1) not in runs:
                continue
            one = runs[(kind, size, 1)]
            n = min(len(ds), len(one))
            o = [ds[k]["orate"] / one[k]["orate"] for k in range(n)]
            l = [ds[k]["lrate"] / one[k]["lrate"] for k in range(n)]
            print(f"  {kind} {size:<7} T={t}: ours {rng(o, '{:.2f}')}x   LAMMPS {rng(l, '{:.2f}')}x")

    print("\npeak RSS / grain (whole process, /usr/bin/time -v; LAMMPS only meaningful at 1 rank)")
    for (kind, size, t), ds in runs.items():
        o = [d["okb"] * 1024 / d["on"] for d in ds]
        l = ""
        if t == 1:
            l = f"   LAMMPS {rng([d['lkb'] * 1024 / d['ln'] for d in ds], '{:.0f}')} B/grain"
        print(f"  {kind} {size:<7} T={t}: ours {rng(o, '{:.0f}')} B/grain{l}")

    up = [(k, ds) for k, ds in runs.items() if k[0] == "uplift"]
    if up:
        print("\nuplift physics check (same scene, different packings and damping per pair; see README)")
        for (kind, size, t), ds in up:
            d = ds[0]
            print(f"  {size} T={t}: steps ours {d['os']} LAMMPS {d['ls']} | F0 ours {d['of0']:.1f}"
                  f" LAMMPS {d['lf0']:.1f} mg | F_post ours {d['ofp']} LAMMPS {d['lfp']} mg")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
