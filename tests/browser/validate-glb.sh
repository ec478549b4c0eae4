#!/usr/bin/env bash
# The Khronos glTF validator on the .glb export (README.md here).
#
#   tests/browser/validate-glb.sh [FILE.glb ...]
#
# Without files it writes one first: `s2m generate assets/hello.wav -o hello.glb` with the
# bundled demo model (cargo run -p s2m-cli). Installs gltf-validator (package-lock.json) into
# tests/browser/node_modules when it is not there yet; needs node and npm.
# Exit status: 0 every file clean (no errors, warnings, infos or hints), 1 not, 2 missing tools.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
for tool in node npm; do
  command -v "$tool" >/dev/null 2>&1 || { echo "tests/browser: missing $tool" >&2; exit 2; }
done
if [ $# -eq 0 ]; then
  command -v cargo >/dev/null 2>&1 || { echo "tests/browser: missing cargo (to write a .glb; or pass FILE.glb)" >&2; exit 2; }
  tmp="$(mktemp -d)"
  trap 'rm -rf "$tmp"' EXIT
  (cd "$root" && cargo run -q -p s2m-cli -- generate assets/hello.wav -o "$tmp/hello.glb" --quiet)
  set -- "$tmp/hello.glb"
fi
# shellcheck source=deps.sh
. "$here/deps.sh"
ensure_node_modules "$here" || exit 2
node "$here/validate-glb.mjs" "$@"
