#!/usr/bin/env bash
# The sampler table of README "Choosing the sampler": the demo model evaluated (the training
# issue's metrics, weights-export/README.md "Evaluation") with DDPM over all 1000 steps and DDIM
# at 10, 20 (scripts/evaluate-demo.sh's run, the CLI's default), 50 and 100 steps, on the
# float16 file that ships. About 30 minutes on 2 cores after evaluate-demo.sh. Writes
# weights-export/results/sampler/sampler.md.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${S2M_DATA:-../shared/data/talkshow-clips}
RUN=${RUN:-runs/demo}
PY=.venv/bin/python
[ -f "$RUN/eval/metrics.json" ] || { echo "missing $RUN/eval: run scripts/evaluate-demo.sh" >&2; exit 1; }
d="$RUN/eval-ddpm1000"
[ -f "$d/metrics.json" ] || $PY -m s2m_export evaluate --model "$RUN/model-f16.safetensors" --talkshow "$DATA" \
    --wav assets/hello.wav --samples 4 --sampler ddpm --steps 1000 --min-clip-frames 90 \
    --threads "${THREADS:-0}" --out "$d"
runs=("DDPM-1000=$d")
for k in 10 20 50 100; do
  d="$RUN/eval-ddim$k"
  [ "$k" != 20 ] || d="$RUN/eval"
  [ -f "$d/metrics.json" ] || $PY -m s2m_export evaluate --model "$RUN/model-f16.safetensors" --talkshow "$DATA" \
      --wav assets/hello.wav --samples 4 --sampler ddim --steps "$k" --min-clip-frames 90 \
      --threads "${THREADS:-0}" --out "$d"
  runs+=("DDIM-$k=$d")
done
mkdir -p weights-export/results/sampler
$PY -m s2m_export compare -o weights-export/results/sampler/sampler.md "${runs[@]}"
