#!/usr/bin/env bash
# The frame-conditioning designs and their ablation (weights-export/RESULTS.md "Frame-level
# conditioning"): fine-tunes of the model that shipped before them (the global prosody vector
# only: BASE, by default the bundled file as of git 6487746, which is stage 3 of
# scripts/train-demo.sh in half precision) with stage 4's settings - the same data, seed,
# learning rate, banded attention and --pos-offset 300 - for $STEPS (1000) steps, differing only
# in their conditioning:
#   none        the global prosody vector only (the ablation's baseline)
#   energy      + the speech level of each motion frame and its change (2 values a frame)
#   mfa+energy  + the prosody encoder's frame-level output too (its mfa layer; 386 values)
#   splice      mfa+energy with --aug-splice 0.5 (a lever against snaps: half the windows go
#               on as another window from a random cut, motion and frame features together)
# LONG=1 adds mfa+energy and mfa-norm+energy (each mfa channel standardised over the window)
# at 2000 steps; SCRATCH=1 adds mfa+energy trained from scratch (no --init, full attention,
# 3500 steps: the issue's quick trial's length). Each run is evaluated as evaluate-demo.sh
# evaluates (DDIM-20, CFG 2.5: metrics and timing), then one table of every run there is:
# weights-export/results/frames/ablation.md. Finished runs are skipped; a cut-off run resumes
# from its checkpoint.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${S2M_DATA:-../shared/data/talkshow-clips}
SPEECH=${S2M_SPEECH:-../shared/data/speech}
BASE=${BASE:-runs/frames/base-f16.safetensors}
OUT=${OUT:-runs/frames}
STEPS=${STEPS:-1000}
RESULTS=weights-export/results/frames
PY=.venv/bin/python
mkdir -p "$OUT" "$RESULTS"
if [ ! -f "$BASE" ]; then
  # The global-vector-only model as it shipped (git history keeps it).
  git show 6487746:assets/models/s2m-demo.safetensors > "$BASE.tmp" && mv "$BASE.tmp" "$BASE"
fi
COMMON=(--talkshow "$DATA" --preset cpu-demo --attn-dropout 0 --min-clip-frames 90
        --threads "${THREADS:-2}" --encoder "$BASE" --checkpoint-every 250 --pos-offset 300)
FINETUNE=(--init "$BASE" --attn-window 8 --lr 1e-3)

# arm NAME TRAIN-FLAGS...: train (or resume) $OUT/NAME, evaluate it, copy its results.
arm() {
  local name=$1 run="$OUT/$1"
  shift
  if [ ! -f "$run/model.safetensors" ]; then
    local resume=()
    [ ! -f "$run/checkpoint.pt" ] || resume=(--resume "$run/checkpoint.pt")
    $PY -m s2m_export train "${COMMON[@]}" "$@" --out "$run" "${resume[@]}"
  fi
  if [ ! -f "$run/eval/timing.json" ]; then
    $PY -m s2m_export finalize "$run/model.safetensors" --half -o "$run/model-f16.safetensors"
    $PY -m s2m_export evaluate --model "$run/model-f16.safetensors" --talkshow "$DATA" \
        --wav assets/hello.wav --samples 4 --sampler ddim --steps 20 --min-clip-frames 90 \
        --threads "${THREADS:-2}" --out "$run/eval"
    $PY -m s2m_export timing --model "$run/model-f16.safetensors" --talkshow "$DATA" \
        --speech "$SPEECH/librispeech_3436-172162-0000.hq.ogg" \
        --speech "$SPEECH/librispeech_5703-47212-0000.hq.ogg" \
        --speech "$SPEECH/talkshow_demo_1st-page.wav" --seeds 3 --long-seconds 0 \
        --threads "${THREADS:-2}" --out "$run/eval"
  fi
  cp "$run/eval/metrics.json" "$RESULTS/metrics-$name.json"
  cp "$run/eval/timing.json" "$RESULTS/timing-$name.json"
  cp "$run/loss.png" "$RESULTS/loss-$name.png"
}

arm none "${FINETUNE[@]}" --steps "$STEPS"
arm energy "${FINETUNE[@]}" --steps "$STEPS" --frame-features energy
arm mfa+energy "${FINETUNE[@]}" --steps "$STEPS" --frame-features mfa+energy
arm splice "${FINETUNE[@]}" --steps "$STEPS" --frame-features mfa+energy --aug-splice 0.5
runs=("global only ($STEPS)=$OUT/none/eval" "+ energy ($STEPS)=$OUT/energy/eval"
      "+ mfa + energy ($STEPS)=$OUT/mfa+energy/eval"
      "+ mfa + energy, splices ($STEPS)=$OUT/splice/eval")
if [ "${LONG:-0}" = 1 ]; then
  arm mfa+energy-2000 "${FINETUNE[@]}" --steps 2000 --frame-features mfa+energy
  arm mfa-norm+energy-2000 "${FINETUNE[@]}" --steps 2000 --frame-features mfa-norm+energy
fi
if [ "${SCRATCH:-0}" = 1 ]; then
  arm scratch-mfa+energy-3500 --steps 3500 --frame-features mfa+energy
fi
[ ! -f "$OUT/mfa+energy-2000/eval/timing.json" ] || runs+=("+ mfa + energy (2000)=$OUT/mfa+energy-2000/eval")
[ ! -f "$OUT/mfa-norm+energy-2000/eval/timing.json" ] || runs+=("+ mfa-norm + energy (2000)=$OUT/mfa-norm+energy-2000/eval")
[ ! -f "$OUT/scratch-mfa+energy-3500/eval/timing.json" ] || runs+=("mfa + energy from scratch (3500)=$OUT/scratch-mfa+energy-3500/eval")
$PY -m s2m_export compare "${runs[@]}" -o "$RESULTS/ablation.md"
