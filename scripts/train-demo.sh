#!/usr/bin/env bash
# Train the bundled demo model from the real TalkSHOW clips in ../shared/data (README
# "Training"): prosody encoder pretraining (espeak-ng + the clips' speech, resemblyzer teacher),
# denoiser training (preset cpu-demo, about 45 minutes on 2 idle CPU cores). Then
# scripts/evaluate-demo.sh evaluates it and installs it as assets/models/s2m-demo.safetensors.
# Run after scripts/test.sh has made .venv. Finished stages are skipped (delete runs/demo to
# start over).
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${S2M_DATA:-../shared/data/talkshow-clips}
RUN=${RUN:-runs/demo}
PY=.venv/bin/python
[ -d "$DATA" ] || { echo "missing $DATA: the TalkSHOW clips (see ../shared/data/README.md)" >&2; exit 1; }
command -v espeak-ng >/dev/null || { echo "espeak-ng missing: apt-get install espeak-ng" >&2; exit 1; }
mkdir -p "$RUN"
if [ ! -f "$RUN/encoder.pt" ]; then
  $PY -m s2m_export pretrain-encoder --talkshow "$DATA" --espeak 1200 --steps 600 --batch 32 \
      --lr 2e-3 --seed 0 -o "$RUN/encoder.pt"
fi
# The committed model: 6000 steps (~30 min on 2 idle cores), then resumed to 9000 (constant
# learning rate after warm-up, so the resume only changes the random stream).
if [ ! -f "$RUN/checkpoint.pt" ]; then
  $PY -m s2m_export train --talkshow "$DATA" --preset cpu-demo --encoder "$RUN/encoder.pt" \
      --steps 6000 --out "$RUN"
fi
$PY -m s2m_export train --talkshow "$DATA" --preset cpu-demo --encoder "$RUN/encoder.pt" \
    --steps 9000 --resume "$RUN/checkpoint.pt" --out "$RUN"
