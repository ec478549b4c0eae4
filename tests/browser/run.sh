#!/usr/bin/env bash
# Headless-Chromium test of the HTML motion preview (README.md here).
#
#   tests/browser/run.sh [PAGE.html]
#
# Without PAGE.html it writes one first (cargo run -p s2m-core --example write_preview, 8 s).
# Installs playwright-core and gltf-validator (package-lock.json) into tests/browser/node_modules
# when they are not there yet. Needs node >= 20, npm and Chromium ($CHROMIUM, or chromium on PATH).
# Exit status: 0 passed, 1 a check failed, 2 something is missing.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"

missing=()
command -v node >/dev/null 2>&1 || missing+=("node >= 20 (Debian: apt-get install -y nodejs)")
command -v npm >/dev/null 2>&1 || missing+=("npm (Debian: apt-get install -y npm)")
chromium="${CHROMIUM:-}"
if [ -z "$chromium" ]; then
  for c in chromium chromium-browser google-chrome google-chrome-stable; do
    if p="$(command -v "$c")"; then chromium="$p"; break; fi
  done
fi
if [ -z "$chromium" ] || [ ! -x "$chromium" ]; then
  missing+=("chromium (Debian: apt-get install -y chromium; or set CHROMIUM=/path/to/chrome)")
fi
if [ $# -eq 0 ] && ! command -v cargo >/dev/null 2>&1; then
  missing+=("cargo (to build the example page; or pass PAGE.html)")
fi
if [ ${#missing[@]} -gt 0 ]; then
  printf 'tests/browser: missing %s\n' "${missing[@]}" >&2
  exit 2
fi
node_major="$(node -p 'process.versions.node.split(".")[0]')"
if [ "$node_major" -lt 20 ]; then
  echo "tests/browser: node $(node --version) is too old; playwright-core needs node >= 20" >&2
  exit 2
fi

if [ $# -gt 1 ]; then
  echo "usage: tests/browser/run.sh [PAGE.html]" >&2
  exit 2
elif [ $# -eq 1 ]; then
  page="$1"
else
  tmp="$(mktemp -d)"
  trap 'rm -rf "$tmp"' EXIT
  page="$tmp/preview.html"
  (cd "$root" && cargo run -q -p s2m-core --example write_preview -- "$page" 8 >/dev/null)
fi

# The locked packages (playwright-core, gltf-validator), installed once.
# shellcheck source=deps.sh
. "$here/deps.sh"
ensure_node_modules "$here" || exit 2

CHROMIUM="$chromium" node "$here/preview.test.mjs" "$page" ${S2M_BROWSER_SHOTS:+--out "$S2M_BROWSER_SHOTS"}
