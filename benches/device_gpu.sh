#!/usr/bin/env bash
# The prepared device check of the speed issue (BENCHMARKS.md "GPU"): on a machine with an NVIDIA
# GPU and no network, run the s2m-gpu report (per-kernel and per-step efficiency against the
# card's measured fp32 peak, plus the matmul tile sweep) and benches/gpu_vs_torch_cuda.py (a
# guided DDPM-1000 sample at the paper config, s2m vs PyTorch CUDA eager on the same card).
#
# Prepare here (builds x86-64 release binaries into .devbin/ and the Vulkan loader deb into .gl/,
# both in .gitignore, so the device tool takes them only when its `carry` names them):
#   benches/device_gpu.sh --prepare
# Then on the device (carry .devbin and .gl), one command, about 5 minutes:
#   benches/device_gpu.sh
# Output: the two tables on stdout and in $OUT (or ./device-out) as report.md, compare.json, log.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
if [ "${1:-}" = "--prepare" ]; then
  cargo build --release -p s2m-cli
  cargo build --release -p s2m-gpu --example report
  mkdir -p .devbin .gl
  cp target/release/s2m target/release/examples/report .devbin/
  if ! ls .gl/*.deb >/dev/null 2>&1; then
    o='-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=/tmp/amd64'
    mkdir -p /tmp/amd64/partial
    # shellcheck disable=SC2086
    apt-get $o update >/dev/null && (cd .gl && apt-get $o download libvulkan1)
  fi
  du -sh .devbin .gl
  exit 0
fi

out="${OUT:-$root/device-out}"
mkdir -p "$out"
for bin in .devbin/s2m .devbin/report; do
  [ -x "$bin" ] || { echo "device_gpu.sh: $bin missing: run benches/device_gpu.sh --prepare here and carry .devbin" >&2; exit 2; }
done
if ! ldconfig -p | grep -q libvulkan; then
  for f in .gl/*.deb; do dpkg -x "$f" /; done
  ldconfig
fi
if [ -f /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json ]; then
  export VK_DRIVER_FILES=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
fi
export PYTHONUNBUFFERED=1 RUST_LOG=info
{
  nvidia-smi --query-gpu=name,driver_version,clocks.max.sm,memory.total --format=csv || true
  echo "== s2m-gpu report (paper config) =="
  S2M_REPORT_CONFIG=paper .devbin/report | tee "$out/report.md"
  echo "== s2m vs PyTorch CUDA eager, guided DDPM-1000 =="
  python3 benches/gpu_vs_torch_cuda.py --s2m .devbin/s2m --steps 1000 --json "$out/compare.json"
} 2>&1 | tee "$out/log"
