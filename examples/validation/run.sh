#!/usr/bin/env bash
# The validation campaign, end to end: the sweeps of this folder through the service (a
# coordinator with local workers on loopback, results in a SQLite file), the depth study of
# the dem crate (cached in docs/validation/depth-runs.json), then the report
# docs/validation.md with its figures. Resubmitting reuses every finished test.
#   bash examples/validation/run.sh            (DB, PORT, WORKERS may be set)
set -euo pipefail
cd "$(dirname "$0")/../.."
DB=${DB:-data/validation.sqlite}
PORT=${PORT:-18414}
WORKERS=${WORKERS:-2}
BIN=${CARGO_TARGET_DIR:-target}/release
cargo build --release -p server -p report
cargo build --release -p dem --example depth_study --example mechanism
submit=()
for f in examples/validation/*.json; do submit+=(--submit "$f"); done
nice -n 19 "$BIN/server" --db "$DB" --listen "127.0.0.1:$PORT" --local-workers "$WORKERS" "${submit[@]}" &
server=$!
trap 'kill "$server" 2>/dev/null || true' EXIT
nice -n 19 "$BIN/examples/depth_study"
nice -n 19 "$BIN/examples/mechanism"
"$BIN/validation-report" --db "$DB" --out docs/validation.md --wait
