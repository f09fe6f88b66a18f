#!/bin/sh
# End-to-end browser test of the VR page against `teleop demo --synthetic-scene`.
#
#   sh services/vr-bridge/web/test/run-e2e.sh
#
# Needs Debian's chromium (/usr/bin/chromium) and Node.js; installs the pinned npm packages
# (playwright-core, iwer) from package-lock.json when node_modules is missing. Screenshots and
# the page's state are kept in ci-artifacts/vr/ at the repository root. TELEOP may name a
# prebuilt binary; otherwise it is built with cargo (CARGO_TARGET_DIR is honoured).
set -eu
web="$(cd "$(dirname "$0")/.." && pwd)"
repo="$(cd "$web/../../.." && pwd)"
artifacts="$repo/ci-artifacts/vr"
mkdir -p "$artifacts"

if [ ! -d "$web/node_modules/playwright-core" ] || [ ! -d "$web/node_modules/iwer" ]; then
  (cd "$web" && npm ci --no-audit --no-fund)
fi
if [ -z "${TELEOP:-}" ]; then
  (cd "$repo" && cargo build -p teleop)
  TELEOP="${CARGO_TARGET_DIR:-$repo/target}/debug/teleop"
fi

log="$artifacts/demo.log"
# A previous run's log would hand its (dead) address to the loop below before the new demo's
# redirection truncates the file: the background job opens it asynchronously.
rm -f "$log"
cd "$repo"
"$TELEOP" demo --synthetic-scene --vr-listen 127.0.0.1:0 --duration 900 > "$log" 2>&1 &
demo=$!
cleanup() { kill "$demo" 2>/dev/null || true; wait "$demo" 2>/dev/null || true; }
trap cleanup EXIT INT TERM

url=""
i=0
while [ $i -lt 120 ]; do
  url="$(sed -n 's/^  vr page   \(http[^ ]*\).*/\1/p' "$log" | head -n 1)"
  [ -n "$url" ] && break
  if ! kill -0 "$demo" 2>/dev/null; then echo "teleop demo exited:"; cat "$log"; exit 1; fi
  sleep 0.5
  i=$((i + 1))
done
if [ -z "$url" ]; then echo "no VR page address from teleop demo:"; cat "$log"; exit 1; fi
echo "VR page at $url"
node "$web/test/e2e.mjs" "$url" "$artifacts"
