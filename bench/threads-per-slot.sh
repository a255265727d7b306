#!/usr/bin/env bash
# Threads per slot: tests per hour of a 2-core worker run as 2 slots x 1 thread (two tests side
# by side, one core each) against 1 slot x 2 threads (the same two tests one after the other on
# both cores), for uplift tests of several grain counts. The measurement behind the worker's
# rule (worker/src/threads.rs, docs/performance.md "Threads per slot").
#
# Usage: bench/threads-per-slot.sh [--repeats N] [--scenes "b10-h1 b10-h3 ..."] [--stop D]
#                                  [--work DIR] [--no-build]
#   --repeats  rounds per scene (default 3); each round runs both ways, alternating which first
#   --scenes   uplift scenes bB-hH: plate width B, H/B (default "b10-h1 b10-h3 b15-h2 b20-h1 b20-h2 b30-h1")
#   --stop     stop_displacement of the tests [d] (default 2: 5,900 steps, as the costs per
#              step of a full test; the ratio does not depend on it)
#   --work     folder for packings and results (default bench/work; packings are reused)
#   --no-build use the existing dem binary
# Environment: CARGO_TARGET_DIR (default target/), DEM (a dem binary, implies --no-build),
#   NICE (e.g. NICE=-15 as root: the runs get their cores on a shared machine).
# Prints per scene: grains, tests/hour both ways (min-max over rounds) and the ratio
# (1 x 2) / (2 x 1) per round; raw rows in WORK/threads-per-slot.tsv.
set -euo pipefail
# NICE=-15 (root): run in a session of its own whose scheduler group gets that nice, so that
# on a shared machine the timed runs get their cores (with autogroup scheduling a process's
# own nice only ranks it within its session). Timings stay meaningful under others' load.
if [ -n "${NICE:-}" ] && [ -z "${BENCH_OWN_SESSION:-}" ]; then
  BENCH_OWN_SESSION=1 exec setsid "$0" "$@"
fi
if [ -n "${NICE:-}" ]; then
  if [ -w /proc/self/autogroup ]; then echo "$NICE" > /proc/self/autogroup; else renice -n "$NICE" $$ > /dev/null; fi
fi

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
REPEATS=3
SCENES="b10-h1 b10-h3 b15-h2 b20-h1 b20-h2 b30-h1"
STOP=2.0
WORK=$ROOT/bench/work
BUILD=1
while [ $# -gt 0 ]; do
  case "$1" in
    --repeats) REPEATS=$2; shift ;;
    --scenes) SCENES=$2; shift ;;
    --stop) STOP=$2; shift ;;
    --work) WORK=$2; shift ;;
    --no-build) BUILD=0 ;;
    -h|--help) sed -n '2,19p' "${BASH_SOURCE[0]}"; exit 0 ;;
    *) echo "unknown argument: $1 (see --help)" >&2; exit 2 ;;
  esac
  shift
done
case "$REPEATS" in ''|*[!0-9]*|0) echo "--repeats wants a positive integer" >&2; exit 2 ;; esac
mkdir -p "$WORK"
WORK=$(cd "$WORK" && pwd)
if [ -n "${DEM:-}" ]; then BUILD=0; else
  TARGET=${CARGO_TARGET_DIR:-$ROOT/target}
  case "$TARGET" in /*) ;; *) TARGET=$ROOT/$TARGET ;; esac
  DEM=$TARGET/release/dem
fi
if [ "$BUILD" -eq 1 ]; then (cd "$ROOT" && CARGO_TARGET_DIR=$TARGET cargo build --release -p dem >&2); fi
[ -x "$DEM" ] || { echo "no dem binary at $DEM" >&2; exit 1; }
say() { echo "[threads-per-slot] $*" >&2; }
now() { date +%s.%N; }
OUT=$WORK/threads-per-slot.tsv
: > "$OUT"

for S in $SCENES; do
  B=${S#b}; B=${B%-h*}; HB=${S#*-h}
  SCENE=$WORK/tps-$S.json
  echo "{\"plate_width\": $B, \"depth_ratio\": $HB, \"v_inf\": 1.0, \"tau\": 1.0, \"stop_displacement\": $STOP}" > "$SCENE"
  PACK=$WORK/tps-$S.pack
  if [ ! -f "$PACK" ]; then
    say "$S: preparing the packing (not timed)"
    "$DEM" prepare "$SCENE" --out "$PACK" --quiet > /dev/null
  fi
  run() { "$DEM" run "$SCENE" --packing "$PACK" --threads "$1" --quiet > "$2"; }
  for R in $(seq 1 "$REPEATS"); do
    for WAY in $( [ $((R % 2)) -eq 1 ] && echo "2x1 1x2" || echo "1x2 2x1"); do
      T0=$(now)
      if [ "$WAY" = 2x1 ]; then
        run 1 "$WORK/tps-a.json" & A=$!
        run 1 "$WORK/tps-b.json" & Bp=$!
        wait "$A" "$Bp"
      else
        run 2 "$WORK/tps-a.json"
        run 2 "$WORK/tps-b.json"
      fi
      T1=$(now)
      GRAINS=$(python3 -c "import json; print(json.load(open('$WORK/tps-a.json'))['grains'])")
      STEPS=$(python3 -c "import json; print(json.load(open('$WORK/tps-a.json'))['steps'])")
      printf '%s\t%s\t%s\t%s\t%s\t%s\n' "$S" "$GRAINS" "$STEPS" "$WAY" "$R" "$(python3 -c "print($T1 - $T0)")" >> "$OUT"
      say "$S round $R: $WAY $(python3 -c "print(f'{$T1 - $T0:.2f}')") s for 2 tests"
    done
  done
done

python3 - "$OUT" <<'EOF'
import sys
from collections import defaultdict
rows = [l.split("\t") for l in open(sys.argv[1]) if l.strip()]
by = defaultdict(lambda: defaultdict(dict))
meta = {}
for s, g, st, way, r, w in rows:
    by[s][int(r)][way] = float(w)
    meta[s] = (int(g), int(st))
def rng(xs, f):
    a, b = f.format(min(xs)), f.format(max(xs))
    return a if a == b else f"{a}-{b}"
print(f"\n{'scene':<8} {'grains':>7} {'steps':>6} {'2 x 1 thread, tests/h':>22} {'1 x 2 threads, tests/h':>23} {'(1 x 2) / (2 x 1)':>18}")
for s, rounds in by.items():
    a = [2 * 3600 / r["2x1"] for r in rounds.values() if "2x1" in r]
    b = [2 * 3600 / r["1x2"] for r in rounds.values() if "1x2" in r]
    q = [r["2x1"] / r["1x2"] for r in rounds.values() if len(r) == 2]
    g, st = meta[s]
    print(f"{s:<8} {g:>7} {st:>6} {rng(a, '{:.0f}'):>22} {rng(b, '{:.0f}'):>23} {rng(q, '{:.2f}'):>18}")
print("tests/h = 2 tests / wall of the pair (processes included); ratio > 1: one test on both cores wins")
EOF
