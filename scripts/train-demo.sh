#!/usr/bin/env bash
# Train the bundled demo model from the real TalkSHOW clips in ../shared/data (README
# "Training"), within 90 minutes on 2 cores: prosody encoder pretraining (espeak-ng + the clips'
# speech, resemblyzer teacher; 9 min 21 s measured), then the denoiser with the `cpu-demo`
# preset, 7000 steps with the learning rate on a cosine from 1e-3 down to 1e-4, the two 2 s
# near-still conan fragments left out (--min-clip-frames 90), and a 78-minute cap
# (--max-minutes) so that the whole run stays within 90 minutes on a slower machine. Then
# scripts/evaluate-demo.sh evaluates it and installs it as assets/models/s2m-demo.safetensors.
# Run after scripts/test.sh has made .venv. A finished encoder is kept (delete runs/demo to
# start over); an interrupted denoiser run continues with --resume.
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
      --lr 2e-3 --seed 0 --threads "${THREADS:-0}" -o "$RUN/encoder.pt"
fi
resume=()
[ ! -f "$RUN/checkpoint.pt" ] || resume=(--resume "$RUN/checkpoint.pt")
$PY -m s2m_export train --talkshow "$DATA" --preset cpu-demo --encoder "$RUN/encoder.pt" \
    --lr-schedule cosine --lr-min 1e-4 --steps 7000 --min-clip-frames 90 --max-minutes 78 \
    --threads "${THREADS:-0}" "${resume[@]}" --out "$RUN"
