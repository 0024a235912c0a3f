#!/usr/bin/env bash
# Rebuild three.bundle.min.js from the three.js release on npm (needs Node and npm; not needed to use wtrack).
# The bundle holds only what three_entry.js exports; the viewer never fetches anything at run time.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
cd "$work"
npm init -y >/dev/null
npm install --silent three@0.187.0 esbuild@0.25.12
cp "$here/three_entry.js" .
npx esbuild three_entry.js --bundle --minify --format=esm --legal-comments=none --outfile="$here/three.bundle.min.js"
cp node_modules/three/LICENSE "$here/THREE_LICENSE"
