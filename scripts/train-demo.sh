#!/usr/bin/env bash
# Train the bundled demo model from the real TalkSHOW clips in ../shared/data (README
# "Training"), within 150 minutes on 2 cores: prosody encoder pretraining (espeak-ng + the clips'
# speech, resemblyzer teacher; 13 min 15 s on the 2-core EPYC VM, corpus synthesis included),
# then the denoiser with the `cpu-demo` preset in four stages: 9000 steps at lr 1e-3, then 6280
# more at lr 3e-4 from the first stage's exported EMA weights (`--init`, a fresh optimiser), then
# 1500 at lr 1e-3 with banded self-attention (`--attn-window 8`: each frame attends to the
# frames within ±8 and to the condition token) from the second stage's weights. Stage 3's
# model is the bundled one. With FRAME_STEPS=N (default 0: off, because no frame-conditioned
# model has met the bundled model's bars yet, weights-export/RESULTS.md), stage 4 trains N
# more steps (2000 in the trials) at lr 1e-3 with frame-level speech conditioning
# (`--frame-features mfa-norm+energy`: the prosody encoder's frame-level output, each channel
# standardised over the window, and the speech level of each motion frame, added to its token) and random absolute positions (`--pos-offset 300`:
# the frames' positional-encoding rows start anywhere in 1..301, so that position is no key to
# a memorised window), from stage 3's weights in half precision (what shipped before; its
# embed_frames starts at zero).
# Every stage trains without the attention weights' dropout (`--attn-dropout 0`: 0.26 s a step
# instead of 0.39 s; the other dropouts stay at 0.05) and without conan's two 2 s near-still
# fragments (`--min-clip-frames 90`). Each denoiser stage has a time budget (`--max-minutes`,
# from what the earlier stages took), so that a slower 2-core machine trains fewer steps
# instead of running past 150 minutes: stage 1 stops early if the 88-minute mark, less stage
# 3's share (STAGE3_MINUTES, default 14) and a minimum for stage 2 (STAGE2_MINUTES, default
# 10), comes first; stage 2 at the 88-minute mark less stage 3's share; stage 3 at the
# 87-minute mark; stage 4 at the 148-minute mark (its data preparation and export, about two
# minutes, come on top). The encoder pretraining has no budget (9-13 minutes measured). On a
# machine as fast as the one the bundled model was trained on, no budget is reached and the
# steps are the ones above. Then scripts/evaluate-demo.sh evaluates it and installs it as
# assets/models/s2m-demo.safetensors.
# Run after scripts/test.sh has made .venv. Finished stages are skipped, and a stage that was
# cut off (a session ends) resumes from its checkpoint (delete runs/demo to start over); the
# budgets count from the start of each invocation.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${S2M_DATA:-../shared/data/talkshow-clips}
RUN=${RUN:-runs/demo}
PY=.venv/bin/python
[ -d "$DATA" ] || { echo "missing $DATA: the TalkSHOW clips (see ../shared/data/README.md)" >&2; exit 1; }
command -v espeak-ng >/dev/null || { echo "espeak-ng missing: apt-get install espeak-ng" >&2; exit 1; }
mkdir -p "$RUN"
T0=$(date +%s)
COMMON=(--talkshow "$DATA" --preset cpu-demo --attn-dropout 0 --min-clip-frames 90 --threads 2)
# Whole minutes from now to the MARK-minute mark of this run, at least 1 (0 means no limit).
minutes_to() { local left=$(( $1 * 60 - ($(date +%s) - T0) )); echo $(( left / 60 < 1 ? 1 : left / 60 )); }
S3=${STAGE3_MINUTES:-14}
if [ ! -f "$RUN/encoder.pt" ]; then
  $PY -m s2m_export pretrain-encoder --talkshow "$DATA" --espeak 1200 --steps 600 --batch 32 \
      --lr 2e-3 --seed 0 --threads 2 -o "$RUN/encoder.pt"
fi
if [ ! -f "$RUN/stage1/model.safetensors" ]; then
  resume=()
  [ ! -f "$RUN/stage1/checkpoint.pt" ] || resume=(--resume "$RUN/stage1/checkpoint.pt")
  $PY -m s2m_export train "${COMMON[@]}" --encoder "$RUN/encoder.pt" --steps 9000 \
      --max-minutes "$(minutes_to $(( 88 - S3 - ${STAGE2_MINUTES:-10} )))" \
      --out "$RUN/stage1" "${resume[@]}"
fi
# Stage 2: the stage-1 model trained further at a lower learning rate, in what is left of the
# 90 minutes less stage 3's share.
if [ ! -f "$RUN/stage2/model.safetensors" ]; then
  resume=()
  [ ! -f "$RUN/stage2/checkpoint.pt" ] || resume=(--resume "$RUN/stage2/checkpoint.pt")
  $PY -m s2m_export train "${COMMON[@]}" --encoder "$RUN/stage1/model.safetensors" \
      --init "$RUN/stage1/model.safetensors" --lr 3e-4 --steps "${CONT_STEPS:-6280}" \
      --max-minutes "$(minutes_to $(( 88 - S3 )))" --out "$RUN/stage2" "${resume[@]}"
fi
# Stage 3: banded self-attention (±8 frames), fine-tuned from stage 2 (the parameters are the
# same; only the mask is new).
if [ ! -f "$RUN/stage3/model.safetensors" ]; then
  resume=()
  [ ! -f "$RUN/stage3/checkpoint.pt" ] || resume=(--resume "$RUN/stage3/checkpoint.pt")
  $PY -m s2m_export train "${COMMON[@]}" --encoder "$RUN/stage2/model.safetensors" \
      --init "$RUN/stage2/model.safetensors" --attn-window 8 --lr 1e-3 --steps 1500 \
      --max-minutes "$(minutes_to 87)" --out "$RUN/stage3" "${resume[@]}"
fi
# Stage 4 (FRAME_STEPS > 0): frame-level speech conditioning and random absolute positions,
# from stage 3 in half precision (what ships as the global-vector-only model). Without it,
# stage 3's run is the result.
if [ "${FRAME_STEPS:-0}" -gt 0 ]; then
  [ -f "$RUN/stage3/model-f16.safetensors" ] || \
    $PY -m s2m_export finalize "$RUN/stage3/model.safetensors" --half -o "$RUN/stage3/model-f16.safetensors"
  if [ ! -f "$RUN/model.safetensors" ]; then
    resume=()
    [ ! -f "$RUN/checkpoint.pt" ] || resume=(--resume "$RUN/checkpoint.pt")
    $PY -m s2m_export train "${COMMON[@]}" --encoder "$RUN/stage3/model-f16.safetensors" \
        --init "$RUN/stage3/model-f16.safetensors" --attn-window 8 --lr 1e-3 \
        --steps "$FRAME_STEPS" --checkpoint-every 250 --frame-features mfa-norm+energy \
        --pos-offset 300 --max-minutes "$(minutes_to 148)" --out "$RUN" "${resume[@]}"
  fi
else
  for f in model.safetensors loss.png train_report.json; do cp "$RUN/stage3/$f" "$RUN/$f"; done
fi
echo "train-demo: $(( ($(date +%s) - T0) / 60 )) min"
