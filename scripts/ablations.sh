#!/usr/bin/env bash
# The paper's ablations at small scale (weights-export/README.md "Ablations"): two denoisers
# trained identically but for lambda_vel (0 vs 0.5), each evaluated with CFG 2.5 and without
# CFG (guidance 1). Uses the demo run's frozen prosody encoder (runs/demo/encoder.pt, from
# scripts/train-demo.sh). The two trainings run side by side, one thread each.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${S2M_DATA:-../shared/data/talkshow-clips}
ENC=${ENC:-runs/demo/encoder.pt}
OUT=${OUT:-runs/ablation}
STEPS=${STEPS:-1500}
PY=.venv/bin/python
[ -f "$ENC" ] || { echo "missing $ENC: run scripts/train-demo.sh first" >&2; exit 1; }
mkdir -p "$OUT"
for lv in 0 0.5; do
  [ -f "$OUT/vel$lv/model.safetensors" ] && continue
  $PY -m s2m_export train --talkshow "$DATA" --preset cpu-demo --encoder "$ENC" --threads 1 \
      --steps "$STEPS" --lambda-vel "$lv" --checkpoint-every 500 --out "$OUT/vel$lv" \
      > "$OUT/vel$lv.log" 2>&1 &
done
wait
for lv in 0 0.5; do
  for g in 2.5 1; do
    d="$OUT/eval-vel$lv-g$g"
    [ -f "$d/metrics.json" ] && continue
    $PY -m s2m_export evaluate --model "$OUT/vel$lv/model.safetensors" --talkshow "$DATA" \
        --guidance "$g" --samples 8 --out "$d" > "$d.log" 2>&1
  done
done
$PY -m s2m_export compare -o "$OUT/ablation.md" \
    "lambda_vel 0.5, CFG 2.5=$OUT/eval-vel0.5-g2.5" "lambda_vel 0.5, no CFG (1.0)=$OUT/eval-vel0.5-g1" \
    "lambda_vel 0, CFG 2.5=$OUT/eval-vel0-g2.5" "lambda_vel 0, no CFG (1.0)=$OUT/eval-vel0-g1"
