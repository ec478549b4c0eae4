#!/usr/bin/env bash
# The frame-conditioning designs and their ablation (weights-export/RESULTS.md "Frame-level
# conditioning"): three fine-tunes of the model that shipped before them (the global prosody
# vector only: BASE, by default the bundled file as of the commit that added this script,
# which is stage 3 of scripts/train-demo.sh in half precision) with stage 4's settings - the
# same data, steps, seed and --pos-offset 300 - that differ only in --frame-features:
#   none        the global prosody vector only (the ablation's baseline)
#   energy      + the speech level of each motion frame and its change (2 values a frame)
#   mfa+energy  + the prosody encoder's frame-level output too (its mfa layer; 386 values)
#   splice      mfa+energy with --aug-splice 0.5 (a lever against snaps: half the windows go
#               on as another window from a random cut, motion and frame features together)
# each evaluated as evaluate-demo.sh evaluates (DDIM-20, CFG 2.5: metrics and timing), then
# one table: weights-export/results/frames/ablation.md. Finished runs are skipped; a cut-off
# run resumes from its checkpoint.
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
for kind in none energy mfa+energy splice; do
  run="$OUT/$kind"
  if [ ! -f "$run/model.safetensors" ]; then
    case "$kind" in
      none) ff=() ;;
      splice) ff=(--frame-features mfa+energy --aug-splice 0.5) ;;
      *) ff=(--frame-features "$kind") ;;
    esac
    resume=(); [ ! -f "$run/checkpoint.pt" ] || resume=(--resume "$run/checkpoint.pt")
    $PY -m s2m_export train --talkshow "$DATA" --preset cpu-demo --attn-dropout 0 \
        --min-clip-frames 90 --threads "${THREADS:-2}" --encoder "$BASE" --init "$BASE" \
        --attn-window 8 --lr 1e-3 --steps "$STEPS" --checkpoint-every 250 --pos-offset 300 \
        "${ff[@]}" --out "$run" "${resume[@]}"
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
  cp "$run/eval/metrics.json" "$RESULTS/metrics-$kind.json"
  cp "$run/eval/timing.json" "$RESULTS/timing-$kind.json"
  cp "$run/loss.png" "$RESULTS/loss-$kind.png"
done
$PY -m s2m_export compare "global only=$OUT/none/eval" "+ energy=$OUT/energy/eval" \
    "+ mfa + energy=$OUT/mfa+energy/eval" "+ mfa + energy, splices=$OUT/splice/eval" \
    -o "$RESULTS/ablation.md"
# With SCRATCH=1, one more run: mfa+energy trained from scratch (no --init, full attention,
# --pos-offset 300, 3500 steps: the issue's quick trial's length), evaluated the same way
# (weights-export/RESULTS.md, "From scratch").
if [ "${SCRATCH:-0}" = 1 ]; then
  run="$OUT/scratch-mfa+energy"
  if [ ! -f "$run/model.safetensors" ]; then
    resume=(); [ ! -f "$run/checkpoint.pt" ] || resume=(--resume "$run/checkpoint.pt")
    $PY -m s2m_export train --talkshow "$DATA" --preset cpu-demo --attn-dropout 0 \
        --min-clip-frames 90 --threads "${THREADS:-2}" --encoder "$BASE" --steps 3500 \
        --checkpoint-every 250 --pos-offset 300 --frame-features mfa+energy --out "$run" "${resume[@]}"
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
  cp "$run/eval/metrics.json" "$RESULTS/metrics-scratch-mfa+energy-3500.json"
  cp "$run/eval/timing.json" "$RESULTS/timing-scratch-mfa+energy-3500.json"
fi
# With LONG=1, the two mfa designs at 2000 steps (the other settings as above; RESULTS.md
# "Two designs and the ablation" and "Speaker-normalised mfa").
if [ "${LONG:-0}" = 1 ]; then
  for kind in mfa+energy mfa-norm+energy; do
    run="$OUT/$kind-2000"
    if [ ! -f "$run/model.safetensors" ]; then
      resume=(); [ ! -f "$run/checkpoint.pt" ] || resume=(--resume "$run/checkpoint.pt")
      $PY -m s2m_export train --talkshow "$DATA" --preset cpu-demo --attn-dropout 0 \
          --min-clip-frames 90 --threads "${THREADS:-2}" --encoder "$BASE" --init "$BASE" \
          --attn-window 8 --lr 1e-3 --steps 2000 --checkpoint-every 250 --pos-offset 300 \
          --frame-features "$kind" --out "$run" "${resume[@]}"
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
    cp "$run/eval/metrics.json" "$RESULTS/metrics-$kind-2000.json"
    cp "$run/eval/timing.json" "$RESULTS/timing-$kind-2000.json"
  done
fi
