#!/usr/bin/env bash
# Fuzz every target for SECONDS each (default 600), two at a time; see fuzz/README.md.
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
secs=${1:-600}
command -v cargo-fuzz >/dev/null || { echo "cargo-fuzz missing: cargo install cargo-fuzz" >&2; exit 1; }
mkdir -p corpus/audio corpus/model corpus/npy logs
cargo +nightly fuzz build audio && cargo +nightly fuzz build model && cargo +nightly fuzz build npy
run() { local t=$1; shift; cargo +nightly fuzz run "$t" "corpus/$t" "$@" -- -max_total_time="$secs" -rss_limit_mb=2048 -print_final_stats=1 > "logs/$t.log" 2>&1 || echo "$t: FOUND A FAILURE (see logs/$t.log, artifacts/$t)"; }
run audio seeds/audio ../crates/s2m-core/tests/fixtures/audio &
run npy seeds/npy &
wait
run model seeds/model ../tests/fixtures
for t in audio model npy; do
  printf '%s: ' "$t"; grep -E "stat::number_of_executed_units|Done [0-9]+ runs" "logs/$t.log" | tail -1 || true
done
