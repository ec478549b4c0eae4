# Sourced by run.sh and validate-glb.sh: installs tests/browser/node_modules from
# package-lock.json (npm ci, the npm registry once) unless every locked package is already
# there at its locked version. Needs node and npm; sets nothing but what it installs.
ensure_node_modules() {
  local here="$1" stale
  stale="$(cd "$here" && node -e '
    const lock = require("./package-lock.json").packages;
    for (const [p, v] of Object.entries(lock)) {
      if (!p) continue;
      let have = null;
      try { have = require("./" + p + "/package.json").version; } catch (e) {}
      if (have !== v.version) { console.log(p); break; }
    }')"
  if [ -n "$stale" ]; then
    (cd "$here" && npm ci --no-audit --no-fund --loglevel=error) || {
      echo "tests/browser: npm ci failed (needs the npm registry once, to fetch the packages of package-lock.json)" >&2
      return 2
    }
  fi
}
