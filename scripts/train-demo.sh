#!/usr/bin/env bash
# Train the bundled demo model from the real TalkSHOW clips in ../shared/data (README
# "Training"): prosody encoder pretraining (espeak-ng + the clips' speech, resemblyzer teacher),
# denoiser training (preset cpu-demo, about an hour on 2 CPU cores), evaluation, and the copy
# to assets/models/. Run after scripts/test.sh has made .venv. Stages can be skipped when their
# outputs exist (delete runs/demo to start over).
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
if [ ! -f "$RUN/model.safetensors" ]; then
  $PY -m s2m_export train --talkshow "$DATA" --preset cpu-demo --encoder "$RUN/encoder.pt" \
      --max-minutes 65 --out "$RUN" ${RESUME:+--resume "$RUN/checkpoint.pt"}
fi
