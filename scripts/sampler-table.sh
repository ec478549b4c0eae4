#!/usr/bin/env bash
# The sampler table of README "Choosing the sampler": the demo model evaluated (the training
# issue's metrics, weights-export/README.md "Evaluation") with DDIM at 10, 20, 50 and 100 steps
# against DDPM over all 1000 steps (scripts/evaluate-demo.sh's run), on the float16 file that
# ships. About 6 minutes on 2 cores after evaluate-demo.sh. Writes
# weights-export/results/sampler/sampler.md.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${S2M_DATA:-../shared/data/talkshow-clips}
RUN=${RUN:-runs/demo}
PY=.venv/bin/python
[ -f "$RUN/eval/metrics.json" ] || { echo "missing $RUN/eval: run scripts/evaluate-demo.sh" >&2; exit 1; }
runs=("DDPM-1000=$RUN/eval")
for k in 10 20 50 100; do
  d="$RUN/eval-ddim$k"
  [ -f "$d/metrics.json" ] || $PY -m s2m_export evaluate --model "$RUN/model-f16.safetensors" --talkshow "$DATA" \
      --wav assets/hello.wav --samples 4 --sampler ddim --steps "$k" --min-clip-frames 90 \
      --threads "${THREADS:-0}" --out "$d"
  runs+=("DDIM-$k=$d")
done
mkdir -p weights-export/results/sampler
$PY -m s2m_export compare -o weights-export/results/sampler/sampler.md "${runs[@]}"
