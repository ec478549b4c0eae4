#!/usr/bin/env bash
# Train the bundled demo model from the real TalkSHOW clips in ../shared/data (README
# "Training"): prosody encoder pretraining (espeak-ng + the clips' speech, resemblyzer teacher;
# 9 min 21 s on the 2-core EPYC VM, corpus synthesis included), then the denoiser with the `cpu-demo` preset in two stages: 9000 steps at lr 1e-3
# (~45 min on 2 idle cores of the Xeon), then 6280 more at lr 3e-4 from the first stage's
# exported EMA weights (`--init`, a fresh optimiser). Then scripts/evaluate-demo.sh evaluates it
# and installs it as assets/models/s2m-demo.safetensors.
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
# Stage 1: 6000 steps, then resumed to 9000 (constant learning rate after warm-up, so the
# resume only changes the random stream). This was the bundled model until stage 2 was added.
if [ ! -f "$RUN/stage1/done" ]; then
  if [ ! -f "$RUN/stage1/checkpoint.pt" ]; then
    $PY -m s2m_export train --talkshow "$DATA" --preset cpu-demo --encoder "$RUN/encoder.pt" \
        --steps 6000 --out "$RUN/stage1"
  fi
  $PY -m s2m_export train --talkshow "$DATA" --preset cpu-demo --encoder "$RUN/encoder.pt" \
      --steps 9000 --resume "$RUN/stage1/checkpoint.pt" --out "$RUN/stage1"
  touch "$RUN/stage1/done"
fi
# Stage 2: the stage-1 model trained further at a lower learning rate.
$PY -m s2m_export train --talkshow "$DATA" --preset cpu-demo --encoder "$RUN/stage1/model.safetensors" \
    --init "$RUN/stage1/model.safetensors" --lr 3e-4 --steps "${CONT_STEPS:-6280}" --out "$RUN"
