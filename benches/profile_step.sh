#!/usr/bin/env bash
# Where a guided step's time goes: a perf profile (DWARF call graphs) of the CLI sampling 10 s
# with the random paper-size model, DDIM-12, CFG 2.5, CPU, attributed to source lines of the
# denoiser (crates/s2m-core/src/mdm/) — each sample goes to the innermost mdm/ line on its
# stack (inlined frames included), so a matmul is charged to the layer line that called it.
# BENCHMARKS.md "Where a guided step's time goes" reads its output.
#
#   benches/profile_step.sh [THREADS]     (default 2; sets the s2m matmul thread variables)
#
# Builds its own release binary with line tables (target/profile-step, ~10 min the first time)
# from the working tree; the sources are copied before the build so the printed lines are the
# ones compiled. Needs perf (linux-perf), cargo and .venv (scripts/test.sh); exits 2 naming what
# is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
threads="${1:-2}"
missing=()
command -v perf >/dev/null || missing+=("perf (apt-get install linux-perf)")
command -v cargo >/dev/null || missing+=("cargo (rustup)")
[[ -x .venv/bin/python ]] || missing+=(".venv/bin/python (run scripts/test.sh)")
if ((${#missing[@]})); then
    printf 'profile_step.sh: missing: %s\n' "${missing[@]}" >&2
    exit 2
fi
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
mkdir "$work/src"
cp -r crates/s2m-core/src/. "$work/src/"
state="HEAD $(git rev-parse --short HEAD), uncommitted:$(git diff --shortstat || true)"
CARGO_PROFILE_RELEASE_DEBUG=line-tables-only nice -n 5 cargo build -q --release -p s2m-cli \
    --target-dir target/profile-step
bin=target/profile-step/release/s2m
.venv/bin/python -m s2m_export export --random --preset paper --seed 0 --date 1970-01-01 \
    -o "$work/paper.safetensors" >/dev/null
.venv/bin/python - "$work/speech10s.wav" <<'EOF'
import sys, wave
import numpy as np
n = 160_000  # 10 s at 16 kHz: 300 motion frames, one window
t = np.arange(n) / 16_000
x = 0.3 * (0.5 + 0.5 * np.sin(2 * np.pi * 4 * t)) * np.sin(2 * np.pi * np.cumsum(120 + 40 * np.sin(0.5 * t)) / 16_000)
with wave.open(sys.argv[1], "wb") as w:
    w.setnchannels(1); w.setsampwidth(2); w.setframerate(16_000)
    w.writeframes((x * 32767).astype("<i2").tobytes())
EOF
export MATMUL_NUM_THREADS="$threads" RAYON_NUM_THREADS="$threads"
echo "# perf: s2m generate, paper model (random), 10 s, DDIM-12, CFG 2.5, CPU, $threads thread(s)"
echo "# $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) CPUs, $(date -u '+%Y-%m-%d %H:%M UTC'), $state"
perf record -q -F 499 --call-graph dwarf,32768 -o "$work/perf.data" -- \
    "$bin" generate "$work/speech10s.wav" --model "$work/paper.safetensors" -o "$work/out.npy" \
    --device cpu --sampler ddim --steps 12 --quiet 2>/dev/null
perf script -i "$work/perf.data" -F tid,ip,sym,srcline --inline 2>/dev/null >"$work/script.txt"
.venv/bin/python - "$work/script.txt" "$work/src" <<'EOF'
import collections, sys
from pathlib import Path

script, src = sys.argv[1], Path(sys.argv[2])
sources = {p.name: p.read_text().splitlines() for p in src.glob("mdm/*.rs")}
by_line, gemm, outside = collections.Counter(), collections.Counter(), collections.Counter()
total = 0
for block in Path(script).read_text().split("\n\n"):
    rows = block.strip("\n").split("\n")[1:]  # first row: the thread id
    frames = []  # (symbol, "file.rs:line")
    for i in range(0, len(rows) - 1, 2):
        parts = rows[i].strip().split(None, 1)
        frames.append((parts[-1], rows[i + 1].strip().split(" ")[0]))
    if not frames:
        continue
    total += 1
    leaf = frames[0][0]
    # The denoiser's frames: s2m_core::mdm functions, at a line of an mdm/ file.
    key = next((s for f, s in frames if "s2m_core::mdm::" in f and s.split(":")[0] in sources), None)
    loading = any("::load" in f or "from_weights" in f or "WeightsFile" in f for f, _ in frames)
    if key is None or loading:  # not the denoiser's forward: the innermost s2m function
        fn = next((f for f, _ in frames if "s2m" in f and "{closure" not in f), None)
        what = "model load" if loading else (fn.split("<")[0][:70] if fn else "other: start-up, I/O, kernel")
        outside[what] += 1
        continue
    by_line[key] += 1
    gemm[key] += any(w in leaf for w in ("gemm", "matrixmultiply", "sgemm"))
loop = sum(by_line.values())
print(f"\n{total} samples; {loop} ({100 * loop / max(total, 1):.1f}%) in the denoiser's forward (mdm/)\n")
print("| mdm/ file:line | source | % of denoiser samples | of which in gemm / matrixmultiply (kernels, packing) |")
print("|---|---|---:|---:|")
for key, n in by_line.most_common():
    if n / loop < 0.005:
        break
    f, line = key.split(":")
    text = sources.get(f, [])[int(line) - 1].strip() if int(line) <= len(sources.get(f, [])) else "?"
    text = text.replace("|", "\\|")[:90]
    print(f"| {f}:{line} | `{text}` | {100 * n / loop:.1f}% | {100 * gemm[key] / n:.0f}% |")
print("\n| outside the denoiser's forward (innermost s2m function) | % of all samples |\n|---|---:|")
for k, n in outside.most_common(8):
    print(f"| {k} | {100 * n / total:.1f}% |")
EOF
