#!/usr/bin/env bash
# The paper's ablations at small scale (weights-export/RESULTS.md "Ablations"): two denoisers
# with the demo's config and seed (the cpu-demo preset with train-demo.sh's --attn-dropout 0
# --min-clip-frames 90), trained for $STEPS steps, identical but for lambda_vel (0.5 vs 0), each
# evaluated with CFG 2.5 and without CFG (guidance 1). Uses the demo run's frozen prosody
# encoder (runs/demo/encoder.pt from scripts/train-demo.sh).
#
# The lambda_vel 0.5 arm is the demo run's own checkpoint at step $STEPS when a copy of it sits
# in $OUT/vel0.5-$STEPS/checkpoint.pt (the config and seed are the same, so it is the same
# training run); otherwise it is trained here, as it was for the committed table.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${S2M_DATA:-../shared/data/talkshow-clips}
ENC=${ENC:-runs/demo/encoder.pt}
OUT=${OUT:-runs/ablation}
STEPS=${STEPS:-3000}
PY=.venv/bin/python
[ -f "$ENC" ] || { echo "missing $ENC: run scripts/train-demo.sh first" >&2; exit 1; }
mkdir -p "$OUT"
train() {  # lambda_vel, run folder
  local resume=()
  [ -f "$2/checkpoint.pt" ] && resume=(--resume "$2/checkpoint.pt")
  $PY -m s2m_export train --talkshow "$DATA" --preset cpu-demo --attn-dropout 0 --min-clip-frames 90 \
      --encoder "$ENC" --threads 1 --steps "$STEPS" --lambda-vel "$1" --out "$2" "${resume[@]}" > "$2.log" 2>&1
}
for lv in 0.5 0; do
  [ -f "$OUT/vel$lv-$STEPS/model.safetensors" ] || train "$lv" "$OUT/vel$lv-$STEPS" &
done
wait
for lv in 0.5 0; do
  for g in 2.5 1; do
    d="$OUT/eval-vel$lv-g$g"
    [ -f "$d/metrics.json" ] && continue
    $PY -m s2m_export evaluate --model "$OUT/vel$lv-$STEPS/model.safetensors" --talkshow "$DATA" \
        --guidance "$g" --samples 8 --threads 1 --out "$d" > "$d.log" 2>&1
  done
done
mkdir -p weights-export/results/ablation
$PY -m s2m_export compare -o weights-export/results/ablation/ablation.md \
    "lambda_vel 0.5, CFG 2.5=$OUT/eval-vel0.5-g2.5" "lambda_vel 0.5, no CFG (1.0)=$OUT/eval-vel0.5-g1" \
    "lambda_vel 0, CFG 2.5=$OUT/eval-vel0-g2.5" "lambda_vel 0, no CFG (1.0)=$OUT/eval-vel0-g1"
for lv in 0.5 0; do for g in 2.5 1; do
  cp "$OUT/eval-vel$lv-g$g/metrics.md" "weights-export/results/ablation/vel$lv-g$g.md"
done; done
