#!/usr/bin/env bash
# Side-by-side benchmark: our `dem` engine against LAMMPS' GRANULAR package on the same 2D
# scenes (see bench/README.md). Runs, one after the other (never concurrently):
#   static contact phase, ~2,800 and ~17,000 grains  (dem bench  vs  lammps/in.run)
#   the uplift test v_inf = 1, tau = 1 to delta_y = 8 d (dem run vs lammps/in.uplift) on
#     uplift-b10: B = 10 d, H/B = 3 (~3,400 grains)
#     uplift-b20: B = 20 d, H/B = 1 (~6,700 grains; Table 1's B = 20 sweeps)
#     uplift-b30: B = 30 d, H/B = 1 (~14,800 grains; Table 1's B = 30 sweep)
# at 1 and 2 threads (ours) / MPI ranks (LAMMPS), and prints the table case, ours, LAMMPS, ratio
# (with --repeats, the range over the repeats; LAMMPS and ours alternate case by case).
#
# Usage: bench/run-side-by-side.sh [--quick] [--prepare-only] [--threads "1 2"] [--repeats N]
#                                  [--cases "static-small ... uplift-b30"] [--work DIR] [--no-build]
#   --quick     tiny sizes and step counts (CI smoke test; asserts nothing about speed)
#   --prepare-only  settle the packings of the chosen cases and stop
#   --threads   thread / rank counts to run (default "1 2")
#   --repeats   runs of every case and thread count (default 1); the table gives min-max
#   --cases     which cases (default "static-small static-large uplift-b10 uplift-b20 uplift-b30";
#               with --quick "static-small static-large uplift-b10")
#   --work      folder for packings, logs and results (default bench/work; packings are reused)
#   --no-build  use the existing dem binary
# Environment: CARGO_TARGET_DIR (default target/), DEM (path of a dem binary, implies --no-build),
#   NICE (e.g. NICE=-15 as root: the runs get their cores on a shared machine).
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
BENCH=$ROOT/bench
DECKS=$BENCH/lammps
QUICK=0
THREADS="1 2"
REPEATS=1
CASES=""
WORK=${BENCH_WORK:-$BENCH/work}
BUILD=1
PREPONLY=0
while [ $# -gt 0 ]; do
  case "$1" in
    --quick) QUICK=1 ;;
    --prepare-only) PREPONLY=1 ;;
    --threads) THREADS=$2; shift ;;
    --repeats) REPEATS=$2; shift ;;
    --cases) CASES=$2; shift ;;
    --work) WORK=$2; shift ;;
    --no-build) BUILD=0 ;;
    -h|--help) sed -n '2,23p' "${BASH_SOURCE[0]}"; exit 0 ;;
    *) echo "unknown argument: $1 (see --help)" >&2; exit 2 ;;
  esac
  shift
done
if [ -z "$CASES" ]; then
  # --quick leaves out the large uplift packings (minutes to settle even for a smoke test).
  if [ "$QUICK" -eq 1 ]; then CASES="static-small static-large uplift-b10"
  else CASES="static-small static-large uplift-b10 uplift-b20 uplift-b30"; fi
fi
for C in $CASES; do
  case "$C" in static-small|static-large|uplift-b10|uplift-b20|uplift-b30) ;;
    *) echo "unknown case: $C (see --help)" >&2; exit 2 ;; esac
done
case "$REPEATS" in ''|*[!0-9]*|0) echo "--repeats wants a positive integer" >&2; exit 2 ;; esac
has_case() { case " $CASES " in *" $1 "*) return 0 ;; *) return 1 ;; esac; }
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
# uplift case -> "B HB": the scene (ours: bench/scenes/uplift-bB-hHB.json) and the deck's -var.
uplift_geom() { case "$1" in uplift-b10) echo "10 3" ;; uplift-b20) echo "20 1" ;; uplift-b30) echo "30 1" ;; esac; }
if [ "$QUICK" -eq 1 ]; then
  TAG=quick
  STEPS=200
  SMALL_LMP="-var W 20 -var NX 14 -var NY 20 -var SEED 4711 -var NPOUR 4000"   # 280 grains
  LARGE_LMP="-var W 40 -var NX 28 -var NY 40 -var SEED 8191 -var NPOUR 6000"   # 1,120 grains
  SMALL_OURS=280; LARGE_OURS=1120
else
  TAG=full
  STEPS=20000
  SMALL_LMP="-var W 80 -var NX 56 -var NY 50 -var SEED 4711 -var NPOUR 24000"  # 2,800 grains
  LARGE_LMP="-var W 240 -var NX 170 -var NY 100 -var SEED 8191 -var NPOUR 36000" # 17,000 grains
  SMALL_OURS=2800; LARGE_OURS=17000
fi
# uplift_setup CASE: sets U_LMP (deck -var), U_SCENE (our scene), U_LPACK, U_OPACK, U_NAME.
uplift_setup() {
  local UB UHB
  read -r UB UHB < <(uplift_geom "$1")
  if [ "$QUICK" -eq 1 ]; then
    # Quick: H/B = 1 to delta_y = 0.05 d (start-up only).
    U_NAME="b$UB-h1"
    U_LMP="-var B $UB -var HB 1 -var DSTOP 0.05"
    U_SCENE=$WORK/uplift-quick-$U_NAME.json
    echo "{\"plate_width\": $UB, \"depth_ratio\": 1, \"v_inf\": 1.0, \"tau\": 1.0, \"stop_displacement\": 0.05}" > "$U_SCENE"
  else
    U_NAME="b$UB-h$UHB"
    U_LMP="-var B $UB -var HB $UHB"
    U_SCENE=$BENCH/scenes/uplift-$U_NAME.json
  fi
  U_LPACK=$WORK/lammps-$TAG-uplift-$U_NAME.restart
  U_OPACK=$WORK/ours-$TAG-uplift-$U_NAME.pack
}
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
  has_case "static-$SIZE" || continue
  if [ "$SIZE" = small ]; then VARS=$SMALL_LMP; NOURS=$SMALL_OURS; else VARS=$LARGE_LMP; NOURS=$LARGE_OURS; fi
  PACK=$WORK/lammps-$TAG-$SIZE.restart
  if [ ! -f "$PACK" ]; then
    say "LAMMPS: settling the $SIZE packing (not timed)"
    # shellcheck disable=SC2086
    lmp $VARS -var OUT "$PACK" -in "$DECKS/in.settle" -log "$LOGS/lammps-settle-$TAG-$SIZE.log" > /dev/null
  fi
  OBENCH=$WORK/ours-$TAG-bench-$NOURS.pack
  if [ ! -f "$OBENCH" ]; then
    say "ours: settling the $SIZE bench packing (not timed)"
    "$DEM" bench --grains "$NOURS" --steps 1 --threads 1 --packing "$OBENCH" > /dev/null
  fi
done
for C in $CASES; do
  case "$C" in uplift-*) ;; *) continue ;; esac
  uplift_setup "$C"
  if [ ! -f "$U_LPACK" ]; then
    say "LAMMPS: settling the $C packing (not timed)"
    # shellcheck disable=SC2086
    lmp $U_LMP -var ONLYPREP 1 -var DECKDIR "$DECKS" -var PACK "$U_LPACK" -in "$DECKS/in.uplift" \
      -log "$LOGS/lammps-settle-$TAG-uplift-$U_NAME.log" > /dev/null
  fi
  if [ ! -f "$U_OPACK" ]; then
    say "ours: preparing the $C packing (not timed)"
    "$DEM" prepare "$U_SCENE" --out "$U_OPACK" --quiet > "$LOGS/ours-prepare-$TAG-uplift-$U_NAME.json"
  fi
done
if [ "$PREPONLY" -eq 1 ]; then say "packings ready in $WORK"; exit 0; fi

# ---- the runs: every repeat runs every case at every thread count, LAMMPS then ours -------------
static_case() {  # static_case SIZE T REPEAT
  local SIZE=$1 T=$2 R=$3 VARS NOURS
  if [ "$SIZE" = small ]; then VARS=$SMALL_LMP; NOURS=$SMALL_OURS; else VARS=$LARGE_LMP; NOURS=$LARGE_OURS; fi
  local PACK=$WORK/lammps-$TAG-$SIZE.restart
  say "[$R/$REPEATS] LAMMPS static $SIZE, $T rank(s), $STEPS steps"
  local LOG=$LOGS/lammps-static-$TAG-$SIZE-np$T-r$R.log
  /usr/bin/time -v -o "$LOG.time" bash -c "$(declare -f lmp_ranks); lmp_ranks $T -var IN '$PACK' -var NSTEPS $STEPS -in '$DECKS/in.run' -log '$LOG'" > /dev/null
  local LT NMOB L_RATE
  LT=$(loop_time "$LOG" "reset_timestep")
  NMOB=$(awk '/atoms in group mobile/ {print $1; exit}' "$LOG")
  L_RATE=$(python3 -c "print($NMOB*$STEPS/$LT)")
  say "[$R/$REPEATS] ours static $SIZE, $T thread(s), $STEPS steps"
  local OUT=$LOGS/ours-static-$TAG-$SIZE-t$T-r$R.json
  local OBENCH=$WORK/ours-$TAG-bench-$NOURS.pack
  /usr/bin/time -v -o "$OUT.time" "$DEM" bench --grains "$NOURS" --steps "$STEPS" --threads "$T" --packing "$OBENCH" > "$OUT"
  local O_N O_RATE
  read -r O_N O_RATE < <(python3 -c "import json; r=json.load(open('$OUT')); print(r['grains'], r['grain_steps_per_s'])")
  record static "$SIZE" "$T" "$O_N" "$O_RATE" "$NMOB" "$L_RATE" "$(peak_kb "$OUT.time")" "$(peak_kb "$LOG.time")" - - - - - - "$R"
}
uplift_case() {  # uplift_case CASE T REPEAT
  local C=$1 T=$2 R=$3
  uplift_setup "$C"
  say "[$R/$REPEATS] LAMMPS $C, $T rank(s)"
  local LOG=$LOGS/lammps-uplift-$TAG-$U_NAME-np$T-r$R.log
  # shellcheck disable=SC2086
  /usr/bin/time -v -o "$LOG.time" bash -c "$(declare -f lmp_ranks); lmp_ranks $T $U_LMP -var PREPARE 0 -var DECKDIR '$DECKS' -var PACK '$U_LPACK' -var FOUT '$WORK/lammps-uplift-$TAG-$U_NAME-np$T-F.dat' -in '$DECKS/in.uplift' -log '$LOG'" > /dev/null
  local LT L_N L_STEPS L_F0 L_FPOST
  LT=$(loop_time "$LOG" "UPLIFT-TIMED-RUN")
  read -r L_N L_STEPS L_F0 L_FPOST < <(awk '/^UPLIFT:/ {for (i=1;i<=NF;i++) {if ($i=="grains") n=$(i+2); if ($i=="steps") s=$(i+2); if ($i=="F0") f=$(i+2); if ($i=="F_post") p=$(i+2)}} END {print n, s, f, p}' "$LOG")
  say "[$R/$REPEATS] ours $C, $T thread(s)"
  local OUT=$LOGS/ours-uplift-$TAG-$U_NAME-t$T-r$R.json
  /usr/bin/time -v -o "$OUT.time" "$DEM" run "$U_SCENE" --packing "$U_OPACK" --threads "$T" --quiet > "$OUT"
  local O_N O_STEPS O_WALL O_F0 O_FPOST
  read -r O_N O_STEPS O_WALL O_F0 O_FPOST < <(python3 -c "import json; r=json.load(open('$OUT')); print(r['grains'], r['steps'], r['wall_s'], r['f0'], r.get('f_post'))")
  record uplift "$U_NAME" "$T" "$O_N" "$O_WALL" "$L_N" "$LT" "$(peak_kb "$OUT.time")" "$(peak_kb "$LOG.time")" "$O_STEPS" "$L_STEPS" "$O_F0" "$L_F0" "$O_FPOST" "$L_FPOST" "$R"
}
for R in $(seq 1 "$REPEATS"); do
  for C in $CASES; do
    for T in $THREADS; do
      case "$C" in
        static-*) static_case "${C#static-}" "$T" "$R" ;;
        uplift-*) uplift_case "$C" "$T" "$R" ;;
      esac
    done
  done
done

# ---- table -----------------------------------------------------------------------------------
python3 "$BENCH/side_by_side_table.py" "$RESULTS" "$TAG"
say "raw results: $RESULTS; logs: $LOGS"
