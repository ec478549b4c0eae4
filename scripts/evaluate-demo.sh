#!/usr/bin/env bash
# Evaluate the demo run (scripts/train-demo.sh) and install it as the bundled model:
# metrics on the validation clips and on unseen speech (weights-export/results/demo/), the
# evaluation summary stamped into the model's provenance, the file written to
# assets/models/s2m-demo.safetensors. What ships is what is evaluated: the run's weights with
# the networks in float16 (finalize --half, $RUN/model-f16.safetensors), sampled as `s2m
# generate` samples by default (DDIM, 20 steps, README "Choosing the sampler";
# scripts/sampler-table.sh adds DDPM-1000 and the other step counts).
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${S2M_DATA:-../shared/data/talkshow-clips}
RUN=${RUN:-runs/demo}
RESULTS=weights-export/results/demo
PY=.venv/bin/python
[ -f "$RUN/model.safetensors" ] || { echo "missing $RUN/model.safetensors: run scripts/train-demo.sh" >&2; exit 1; }
HALF="$RUN/model-f16.safetensors"
$PY -m s2m_export finalize "$RUN/model.safetensors" --half -o "$HALF"
$PY -m s2m_export evaluate --model "$HALF" --talkshow "$DATA" \
    --wav assets/hello.wav --samples 4 --sampler ddim --steps 20 --min-clip-frames 90 \
    --threads "${THREADS:-0}" --out "$RUN/eval"
# Timing, snaps and beats (the s2m binary makes the 60 s windowed run: build it first).
SPEECH=${S2M_SPEECH:-../shared/data/speech}
CLI=${S2M_CLI:-target/release/s2m}
[ -x "$CLI" ] || cargo build --release -p s2m-cli
$PY -m s2m_export timing --model "$HALF" --talkshow "$DATA" \
    --speech "$SPEECH/librispeech_3436-172162-0000.hq.ogg" \
    --speech "$SPEECH/librispeech_5703-47212-0000.hq.ogg" \
    --speech "$SPEECH/talkshow_demo_1st-page.wav" --seeds 3 --cli "$CLI" \
    --threads "${THREADS:-0}" --out "$RUN/eval"
mkdir -p "$RESULTS"
cp "$RUN/eval/metrics.md" "$RUN/eval/metrics.json" "$RUN/eval/metrics.png" "$RUN/loss.png" \
   "$RUN/eval/timing.md" "$RUN/eval/timing.json" "$RUN/train_report.json" "$RESULTS/"
for s in 1 2 3; do
  [ ! -f "$RUN/stage$s/loss.png" ] || cp "$RUN/stage$s/loss.png" "$RESULTS/loss-stage$s.png"
done
$PY -m s2m_export finalize "$HALF" --metrics "$RUN/eval/metrics.json" \
    --command-line "scripts/train-demo.sh (= python -m s2m_export pretrain-encoder --talkshow DATA --espeak 1200 --steps 600 --batch 32 --lr 2e-3 --seed 0 --threads 2 -o encoder.pt; python -m s2m_export train --talkshow DATA --preset cpu-demo --attn-dropout 0 --min-clip-frames 90 --threads 2 --encoder encoder.pt --steps 9000 --out runs/demo/stage1; the same with --encoder stage1.safetensors --init stage1.safetensors --lr 3e-4 --steps 6280 --out runs/demo/stage2; the same with --encoder stage2.safetensors --init stage2.safetensors --attn-window 8 --lr 1e-3 --steps 1500 --out runs/demo/stage3), 2 cores: encoder and stages 1-2 66 min on one VM, stage 3 12 min on a slower one" \
    --data-description "TalkSHOW SMPL-X fits (Yi et al., CVPR 2023; test-split clips as published in the ProbTalk and TFG_final demo folders): 6 training clips, 58 s, speakers chemistry, conan, oliver, seth (conan's two 2 s fragments 115700-00_01_40-00_01_42 and 116212-00_02_47-00_02_49 left out of the denoiser's training), left-right mirrored copies added; validation clips held back: conan/115563-00_01_35-00_01_45, oliver/214542-00_01_17-00_01_27. Prosody encoder (ours, not SeamlessExpressive's): pretrained on 1200 espeak-ng utterances (8 English voices x 16 variants, random rate/pitch/loudness/pauses) + the 8 training clips' speech, predicting the espeak settings, F0/energy/pause statistics and resemblyzer 0.1.4's GE2E voice embedding (Apache-2.0), then frozen" \
    --half -o assets/models/s2m-demo.safetensors
