#!/usr/bin/env bash
# Wall time of `s2m generate --device cpu` with the bundled model for each sampler of README
# "Choosing the sampler" (model load, decoding and writing included), on one window of real
# speech (the first 9.5 s of a ../shared/data clip, or SPEECH=FILE). Release build; REPEATS runs
# each (default 3), interleaved; prints a markdown table of the median and the minimum.
set -euo pipefail
cd "$(dirname "$0")/.."
SPEECH=${SPEECH:-../shared/data/speech/talkshow_demo_1st-page.wav}
REPEATS=${REPEATS:-3}
[ -f "$SPEECH" ] || { echo "missing $SPEECH (../shared/data, or set SPEECH=FILE)" >&2; exit 1; }
cargo build --release -q -p s2m-cli
S2M=target/release/s2m
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
# One window: 9.5 s at 16 kHz, written by the reference's reader (any format in).
.venv/bin/python - "$SPEECH" "$work/in.wav" <<'PY'
import sys
from s2m_export import audio
x, sr = audio.read_any(sys.argv[1])
audio.write_wav(sys.argv[2], audio.resample_to_16k(x, sr)[: 16000 * 19 // 2], 16000)
PY
samplers=("ddim 10" "ddim 20" "ddim 50" "ddim 100" "ddpm 1000")
declare -A times
for ((r = 0; r < REPEATS; r++)); do
  for s in "${samplers[@]}"; do
    set -- $s
    t0=$(date +%s.%N)
    "$S2M" generate "$work/in.wav" --device cpu --sampler "$1" --steps "$2" -o "$work/m.npy" --quiet
    t1=$(date +%s.%N)
    times[$s]="${times[$s]:-} $(awk -v a="$t0" -v b="$t1" 'BEGIN {print b - a}')"
  done
done
echo "| sampler | median s | min s |"
echo "|---|---:|---:|"
for s in "${samplers[@]}"; do
  set -- $s
  echo "${times[$s]}" | tr ' ' '\n' | sed '/^$/d' | sort -g | awk -v n="${1^^}-$2" \
    '{v[NR]=$1} END {printf "| %s | %.2f | %.2f |\n", n, v[int((NR+1)/2)], v[1]}'
done
echo
echo "machine: $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) CPUs; $(git rev-parse --short HEAD)$(git diff --quiet || echo ' (uncommitted changes)'); $(date -u +%F)"
