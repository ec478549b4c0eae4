#!/usr/bin/env bash
# The one test command (README "Test"): installs what the tests need on a Debian 12 machine,
# then runs every check. Idempotent; re-running reuses the venv and target/.
set -euo pipefail
cd "$(dirname "$0")/.."
step() { printf '\n=== %s ===\n' "$*"; }

step "system packages (lavapipe for the GPU tests, espeak-ng for the data tests, node + chromium for the preview test)"
need=()
for p in mesa-vulkan-drivers libvulkan1 python3-venv espeak-ng chromium; do
  dpkg -s "$p" >/dev/null 2>&1 || need+=("$p")
done
command -v cc >/dev/null 2>&1 || need+=(build-essential) # the linker rustc calls
command -v node >/dev/null 2>&1 || need+=(nodejs)
command -v npm >/dev/null 2>&1 || need+=(npm)
if [ ${#need[@]} -gt 0 ]; then
  sudo=""
  if [ "$(id -u)" != 0 ]; then
    command -v sudo >/dev/null 2>&1 || { echo "need root or sudo to install: ${need[*]}" >&2; exit 1; }
    sudo="sudo"
  fi
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "${need[@]}"
fi

step "python venv (.venv) with the pinned reference stack"
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/pip install -q -e 'weights-export[test,train]'

step "rust components"
if ! command -v cargo >/dev/null 2>&1; then
  [ -x "$HOME/.cargo/bin/cargo" ] && export PATH="$HOME/.cargo/bin:$PATH"
fi
command -v cargo >/dev/null 2>&1 || {
  echo "cargo not found: install rustup (https://rustup.rs); rust-toolchain.toml pins 1.95.0" >&2
  exit 1
}
rustup component add rustfmt clippy >/dev/null 2>&1 || true
cargo --version

step "formatting"
cargo fmt --all --check

step "CLI build (the Python tests run the s2m binary on a trained toy model)"
cargo build -p s2m-cli  # debug: the same build `cargo test` reuses below

step "python reference, data and training tests"
# Required, not skipped: the real clips in ../shared/data, espeak-ng and the s2m binary.
S2M_REQUIRE_DATA=1 S2M_REQUIRE_CLI=1 .venv/bin/python -m pytest -q weights-export/tests

step "clippy"
cargo clippy --workspace --all-targets -- -D warnings

step "rust tests (GPU tests on lavapipe, required)"
# Headless: Mesa's device-select layer prints "XDG_RUNTIME_DIR is invalid" for every Vulkan
# instance the test processes create; the layer only reorders adapters, which wgpu does itself.
# (The s2m binary does the same on its own; its tests check that with this variable removed.)
if [ -z "${XDG_RUNTIME_DIR:-}" ] && [ -z "${WAYLAND_DISPLAY:-}" ]; then export NODEVICE_SELECT=1; fi
S2M_REQUIRE_DATA=1 S2M_REQUIRE_GPU=1 cargo test --workspace -- --include-ignored --skip ten_minutes_stream_exactly --skip corpus_slow # runs the #[ignore]d GPU tests; the slow 10-min stream stays off

step "HTML preview in headless Chromium (tests/browser)"
tests/browser/run.sh

step "GLB through the Khronos glTF validator (tests/browser/validate-glb.sh: no errors, warnings, infos or hints)"
tests/browser/validate-glb.sh

step "benches compile"
cargo bench --workspace --no-run

step "docs"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps

printf '\nall checks passed\n'
