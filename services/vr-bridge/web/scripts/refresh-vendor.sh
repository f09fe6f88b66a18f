#!/bin/sh
# Refreshes the vendored three.js in static/js/vendor/three from the version pinned in
# package.json (exact version, recorded in package-lock.json). Run from anywhere:
#   sh services/vr-bridge/web/scripts/refresh-vendor.sh
# To move to a new three.js: change the version in package.json, run this, commit both.
set -eu
web="$(cd "$(dirname "$0")/.." && pwd)"
cd "$web"
npm ci --no-audit --no-fund
src="$web/node_modules/three"
dst="$web/static/js/vendor/three"
rm -rf "$dst"
mkdir -p "$dst/addons/controls"
cp "$src/build/three.module.js" "$src/build/three.core.js" "$dst/"
cp "$src/examples/jsm/controls/OrbitControls.js" "$dst/addons/controls/"
cp "$src/LICENSE" "$dst/LICENSE"
version="$(node -p "require('$src/package.json').version")"
printf 'three.js %s from the npm registry (package "three"), MIT licence (LICENSE).\nFiles: build/three.module.js, build/three.core.js, examples/jsm/controls/OrbitControls.js.\nRefresh with web/scripts/refresh-vendor.sh.\n' "$version" > "$dst/VERSION"
echo "vendored three.js $version into $dst"
