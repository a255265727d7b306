#!/usr/bin/env bash
# Side-by-side benchmark: our `dem` engine against LAMMPS' GRANULAR package on the same 2D
# scenes (see bench/README.md). Runs, one after the other (never concurrently):
#   static contact phase, ~2,800 and ~17,000 grains  (dem bench  vs  lammps/in.run)
#   the uplift test B = 10 d, H/B = 3, v_inf = 1, tau = 1 to delta_y = 8 d
#                                                    (dem run    vs  lammps/in.uplift)
# at 1 and 2 threads (ours) / MPI ranks (LAMMPS), and prints the table case, ours, LAMMPS, ratio.
#
# Usage: bench/run-side-by-side.sh [--quick] [--prepare-only] [--threads "1 2"] [--work DIR] [--no-build]
#   --quick     tiny sizes and step counts (CI smoke test; asserts nothing about speed)
#   --prepare-only  settle the packings (LAMMPS static + uplift, ours uplift) and stop
#   --threads   thread / rank counts to run (default "1 2")
#   --work      folder for packings, logs and results (default bench/work; packings are reused)
#   --no-build  use the existing dem binary
# Environment: CARGO_TARGET_DIR (default target/), DEM (path of a dem binary, implies --no-build).
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
BENCH=$ROOT/bench
DECKS=$BENCH/lammps
QUICK=0
THREADS="1 2"
WORK=${BENCH_WORK:-$BENCH/work}
BUILD=1
PREPONLY=0
while [ $# -gt 0 ]; do
  case "$1" in
    --quick) QUICK=1 ;;
    --prepare-only) PREPONLY=1 ;;
    --threads) THREADS=$2; shift ;;
    --work) WORK=$2; shift ;;
    --no-build) BUILD=0 ;;
    -h|--help) sed -n '2,15p' "${BASH_SOURCE[0]}"; exit 0 ;;
    *) echo "unknown argument: $1 (see --help)" >&2; exit 2 ;;
  esac
  shift
done
mkdir -p "$WORK/logs"
WORK=$(cd "$WORK" && pwd)
LOGS=$WORK/logs
export OMP_NUM_THREADS=1

say() { echo "[bench] $*" >&2; }

# ---- tools -----------------------------------------------------------------------------------
apt_install() {
  if [ "$(id -u)" -eq 0 ]; then SUDO=""; else SUDO="sudo"; fi
  $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "$@" >/dev/null
}
if ! command -v lmp >/dev/null 2>&1; then say "installing LAMMPS (apt-get install lammps)"; apt_install lammps; fi
if ! command -v mpirun >/dev/null 2>&1; then say "installing mpirun (openmpi-bin)"; apt_install openmpi-bin; fi
if [ ! -x /usr/bin/time ]; then say "installing GNU time"; apt_install time; fi
command -v python3 >/dev/null 2>&1 || { echo "python3 is needed to parse results" >&2; exit 1; }

# ---- our engine ------------------------------------------------------------------------------
if [ -n "${DEM:-}" ]; then
  BUILD=0
else
  TARGET=${CARGO_TARGET_DIR:-$ROOT/target}
  case "$TARGET" in /*) ;; *) TARGET=$ROOT/$TARGET ;; esac
  DEM=$TARGET/release/dem
fi
if [ "$BUILD" -eq 1 ]; then
  say "building dem (cargo build --release -p dem, target $TARGET)"
  (cd "$ROOT" && CARGO_TARGET_DIR=$TARGET cargo build --release -p dem >&2)
fi
[ -x "$DEM" ] || { echo "no dem binary at $DEM" >&2; exit 1; }

# ---- sizes -----------------------------------------------------------------------------------
if [ "$QUICK" -eq 1 ]; then
  TAG=quick
  STEPS=200
  SMALL_LMP="-var W 20 -var NX 14 -var NY 20 -var SEED 4711 -var NPOUR 4000"   # 280 grains
  LARGE_LMP="-var W 40 -var NX 28 -var NY 40 -var SEED 8191 -var NPOUR 6000"   # 1,120 grains
  SMALL_OURS=280; LARGE_OURS=1120
  UPLIFT_LMP="-var HB 1 -var DSTOP 0.05"                                       # B = 10, H/B = 1
  SCENE=$WORK/uplift-quick.json
  echo '{"plate_width": 10, "depth_ratio": 1, "v_inf": 1.0, "tau": 1.0, "stop_displacement": 0.05}' > "$SCENE"
else
  TAG=full
  STEPS=20000
  SMALL_LMP="-var W 80 -var NX 56 -var NY 50 -var SEED 4711 -var NPOUR 24000"  # 2,800 grains
  LARGE_LMP="-var W 240 -var NX 170 -var NY 100 -var SEED 8191 -var NPOUR 36000" # 17,000 grains
  SMALL_OURS=2800; LARGE_OURS=17000
  UPLIFT_LMP=""                                                                # deck defaults
  SCENE=$BENCH/scenes/uplift-b10-h3.json
fi
RESULTS=$WORK/results-$TAG.tsv
: > "$RESULTS"
record() { printf '%s\n' "$(IFS=$'\t'; echo "$*")" >> "$RESULTS"; }

lmp_ranks() {  # lmp_ranks NP args...: LAMMPS on NP MPI ranks (1: plain lmp)
  local np=$1; shift
  if [ "$np" -eq 1 ]; then lmp "$@"; else mpirun --allow-run-as-root -np "$np" --bind-to core lmp "$@"; fi
}
loop_time() {  # loop_time LOG [MARKER]: seconds of the first "Loop time" after MARKER
  awk -v m="${2:-}" 'm=="" || index($0,m)==1 {on=1} on && /^Loop time of/ {print $4; exit}' "$1"
}
peak_kb() { awk -F: '/Maximum resident set size/ {gsub(/ /,"",$2); print $2}' "$1"; }

# ---- packings (prepared once, kept in $WORK, never timed) ---------------------------------------
for SIZE in small large; do
  if [ "$SIZE" = small ]; then VARS=$SMALL_LMP; else VARS=$LARGE_LMP; fi
  PACK=$WORK/lammps-$TAG-$SIZE.restart
  if [ ! -f "$PACK" ]; then
    say "LAMMPS: settling the $SIZE packing (not timed)"
    # shellcheck disable=SC2086
    lmp $VARS -var OUT "$PACK" -in "$DECKS/in.settle" -log "$LOGS/lammps-settle-$TAG-$SIZE.log" > /dev/null
  fi
done
LPACK=$WORK/lammps-$TAG-uplift.restart
if [ ! -f "$LPACK" ]; then
  say "LAMMPS: settling the uplift packing (not timed)"
  # shellcheck disable=SC2086
  lmp $UPLIFT_LMP -var ONLYPREP 1 -var DECKDIR "$DECKS" -var PACK "$LPACK" -in "$DECKS/in.uplift" \
    -log "$LOGS/lammps-settle-$TAG-uplift.log" > /dev/null
fi
OPACK=$WORK/ours-$TAG-uplift.pack
if [ ! -f "$OPACK" ]; then
  say "ours: preparing the uplift packing (not timed)"
  "$DEM" prepare "$SCENE" --out "$OPACK" --quiet > "$LOGS/ours-prepare-$TAG-uplift.json"
fi
if [ "$PREPONLY" -eq 1 ]; then say "packings ready in $WORK"; exit 0; fi

# ---- static contact phase --------------------------------------------------------------------
for SIZE in small large; do
  if [ "$SIZE" = small ]; then VARS=$SMALL_LMP; NOURS=$SMALL_OURS; else VARS=$LARGE_LMP; NOURS=$LARGE_OURS; fi
  PACK=$WORK/lammps-$TAG-$SIZE.restart
  for T in $THREADS; do
    say "LAMMPS static $SIZE, $T rank(s), $STEPS steps"
    LOG=$LOGS/lammps-static-$TAG-$SIZE-np$T.log
    /usr/bin/time -v -o "$LOG.time" bash -c "$(declare -f lmp_ranks); lmp_ranks $T -var IN '$PACK' -var NSTEPS $STEPS -in '$DECKS/in.run' -log '$LOG'" > /dev/null
    LT=$(loop_time "$LOG" "reset_timestep")
    NMOB=$(awk '/atoms in group mobile/ {print $1; exit}' "$LOG")
    L_RATE=$(python3 -c "print($NMOB*$STEPS/$LT)")
    say "ours static $SIZE, $T thread(s), $STEPS steps (packing settled once, cached in $WORK)"
    OUT=$LOGS/ours-static-$TAG-$SIZE-t$T.json
    OBENCH=$WORK/ours-$TAG-bench-$NOURS.pack
    [ -f "$OBENCH" ] || "$DEM" bench --grains "$NOURS" --steps 1 --threads 1 --packing "$OBENCH" > /dev/null
    /usr/bin/time -v -o "$OUT.time" "$DEM" bench --grains "$NOURS" --steps "$STEPS" --threads "$T" --packing "$OBENCH" > "$OUT"
    read -r O_N O_RATE < <(python3 -c "import json; r=json.load(open('$OUT')); print(r['grains'], r['grain_steps_per_s'])")
    record static "$SIZE" "$T" "$O_N" "$O_RATE" "$NMOB" "$L_RATE" "$(peak_kb "$OUT.time")" "$(peak_kb "$LOG.time")"
  done
done

# ---- uplift test -----------------------------------------------------------------------------
for T in $THREADS; do
  say "LAMMPS uplift, $T rank(s)"
  LOG=$LOGS/lammps-uplift-$TAG-np$T.log
  # shellcheck disable=SC2086
  /usr/bin/time -v -o "$LOG.time" bash -c "$(declare -f lmp_ranks); lmp_ranks $T $UPLIFT_LMP -var PREPARE 0 -var DECKDIR '$DECKS' -var PACK '$LPACK' -var FOUT '$WORK/lammps-uplift-$TAG-np$T-F.dat' -in '$DECKS/in.uplift' -log '$LOG'" > /dev/null
  LT=$(loop_time "$LOG" "UPLIFT-TIMED-RUN")
  read -r L_N L_STEPS L_F0 L_FPOST < <(awk '/^UPLIFT:/ {for (i=1;i<=NF;i++) {if ($i=="grains") n=$(i+2); if ($i=="steps") s=$(i+2); if ($i=="F0") f=$(i+2); if ($i=="F_post") p=$(i+2)}} END {print n, s, f, p}' "$LOG")
  say "ours uplift, $T thread(s)"
  OUT=$LOGS/ours-uplift-$TAG-t$T.json
  /usr/bin/time -v -o "$OUT.time" "$DEM" run "$SCENE" --packing "$OPACK" --threads "$T" --quiet > "$OUT"
  read -r O_N O_STEPS O_WALL O_F0 O_FPOST < <(python3 -c "import json; r=json.load(open('$OUT')); print(r['grains'], r['steps'], r['wall_s'], r['f0'], r.get('f_post'))")
  record uplift "-" "$T" "$O_N" "$O_WALL" "$L_N" "$LT" "$(peak_kb "$OUT.time")" "$(peak_kb "$LOG.time")" "$O_STEPS" "$L_STEPS" "$O_F0" "$L_F0" "$O_FPOST" "$L_FPOST"
done

# ---- table -----------------------------------------------------------------------------------
python3 - "$RESULTS" "$TAG" <<'EOF'
import sys
rows = [l.rstrip("\n").split("\t") for l in open(sys.argv[1]) if l.strip()]
tag = sys.argv[2]
print(f"\nside by side ({tag}; ours = dem, LAMMPS = Debian lmp, GRANULAR gran/hooke/history; one run, this machine)")
print(f"{'case':<34} {'ours':>14} {'LAMMPS':>14} {'ratio':>8}")
rate = {}
for r in rows:
    kind, size, t = r[0], r[1], int(r[2])
    if kind == "static":
        on, orate, ln, lrate = int(r[3]), float(r[4]), int(r[5]), float(r[6])
        rate[("ours", size, t)], rate[("lmp", size, t)] = orate, lrate
        case = f"static {size} ({on}/{ln} gr), {t} thr"
        print(f"{case:<34} {orate:>10.3e} g/s {lrate:>10.3e} g/s {orate/lrate:>7.2f}x")
    else:
        on, ow, ln, lw = int(r[3]), float(r[4]), int(r[5]), float(r[6])
        os_, ls_ = int(r[9]), int(r[10])
        rate[("ours", "uplift", t)], rate[("lmp", "uplift", t)] = on*os_/ow, ln*ls_/lw
        case = f"uplift wall ({on}/{ln} gr), {t} thr"
        print(f"{case:<34} {ow:>12.3f} s {lw:>12.3f} s {lw/ow:>7.2f}x")
        case = f"  uplift grain-steps/s, {t} thr"
        print(f"{case:<34} {on*os_/ow:>10.3e} g/s {ln*ls_/lw:>10.3e} g/s {(on*os_/ow)/(ln*ls_/lw):>7.2f}x")
print("ratio = ours speed / LAMMPS speed (rates: grain-steps/s; uplift: LAMMPS wall / our wall)")
ts = sorted({int(r[2]) for r in rows})
if len(ts) > 1 and 1 in ts:
    print("\nthread scaling (rate at T / rate at 1)")
    for size in ("small", "large", "uplift"):
        for t in ts[1:]:
            try:
                print(f"  {size:<7} T={t}: ours {rate[('ours',size,t)]/rate[('ours',size,1)]:.2f}x"
                      f"   LAMMPS {rate[('lmp',size,t)]/rate[('lmp',size,1)]:.2f}x")
            except KeyError:
                pass
print("\npeak RSS / grain (whole process, /usr/bin/time -v; LAMMPS only meaningful at 1 rank)")
for r in rows:
    t = int(r[2])
    label = f"{r[0]} {r[1] if r[1] != '-' else ''}".strip()
    okb, lkb = float(r[7]), float(r[8])
    l = f"   LAMMPS {lkb*1024/int(r[5]):8.0f} B/grain ({lkb/1024:.1f} MiB)" if t == 1 else ""
    print(f"  {label:<13} T={t}: ours {okb*1024/int(r[3]):8.0f} B/grain ({okb/1024:.1f} MiB){l}")
up = [r for r in rows if r[0] == "uplift"]
if up:
    print("\nuplift physics check (same scene, different contact damping per pair; see README)")
    for r in up:
        print(f"  T={r[2]}: steps ours {r[9]} LAMMPS {r[10]} | F0 ours {float(r[11]):.1f} LAMMPS {float(r[12]):.1f} mg"
              f" | F_post ours {r[13]} LAMMPS {r[14]} mg")
EOF
say "raw results: $RESULTS; logs: $LOGS"
