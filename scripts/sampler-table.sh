#!/usr/bin/env bash
# The sampler table of weights-export/RESULTS.md "Choosing the sampler" (README "Choosing the
# sampler" states its conclusion): the shipped model, assets/models/s2m-demo.safetensors,
# evaluated (the training issue's metrics, weights-export/README.md "Evaluation") with DDPM over
# all 1000 steps and DDIM at 10, 20 (the CLI's default), 50 and 100 steps. About 30-40 minutes
# on 2 cores. Writes weights-export/results/sampler/: sampler.md (the table and the weights it
# measured) and one metrics JSON per sampler, each naming the weights it measured
# (`model_weights_sha256`), which weights-export/tests/test_shipped.py checks against the
# shipped file.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${S2M_DATA:-../shared/data/talkshow-clips}
MODEL=${MODEL:-assets/models/s2m-demo.safetensors}
WORK=${WORK:-runs/sampler}
OUT=weights-export/results/sampler
PY=.venv/bin/python
runs=()
for s in ddpm1000 ddim10 ddim20 ddim50 ddim100; do
  d="$WORK/$s"
  case $s in
    ddpm*) args=(--sampler ddpm --steps "${s#ddpm}"); label="DDPM-${s#ddpm}" ;;
    *) args=(--sampler ddim --steps "${s#ddim}"); label="DDIM-${s#ddim}" ;;
  esac
  [ -f "$d/metrics.json" ] || $PY -m s2m_export evaluate --model "$MODEL" --talkshow "$DATA" \
      --wav assets/hello.wav --samples 4 "${args[@]}" --min-clip-frames 90 \
      --threads "${THREADS:-0}" --out "$d"
  runs+=("$label=$d")
done
mkdir -p "$OUT"
$PY -m s2m_export compare -o "$OUT/sampler.md" "${runs[@]}"
for s in ddpm1000 ddim10 ddim20 ddim50 ddim100; do cp "$WORK/$s/metrics.json" "$OUT/$s.json"; done
digest=$($PY -c 'import sys; from s2m_export.export import weights_digest; print(weights_digest(sys.argv[1]))' "$MODEL")
printf '\nMeasured on `%s`, weights sha256 `%s` (tensors and config: `export.weights_digest`), by `scripts/sampler-table.sh`.\n' \
    "$MODEL" "$digest" >> "$OUT/sampler.md"
