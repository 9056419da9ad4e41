#!/bin/sh
# Rebuild viewer.min.js (three + GLTFLoader + player.js in one minified script) from the npm registry.
# Development only, not run by CI:  sh rigging/outputs/web/build.sh   (needs node and npm)
set -e
here=$(cd "$(dirname "$0")" && pwd)
work=$(mktemp -d)
cd "$work"
npm init -y >/dev/null
npm install --silent three@0.187.0 esbuild@0.28.2
cp "$here/player.js" .
{
  echo "/* ema-rig web player. Bundles three.js $(node -p 'JSON.parse(require("fs").readFileSync("node_modules/three/package.json")).version') (https://threejs.org):"
  sed 's/^/ * /' node_modules/three/LICENSE
  echo " */"
  npx esbuild player.js --bundle --minify --format=iife --global-name=EmaPlayer --legal-comments=none
} > "$here/viewer.min.js"
rm -rf "$work"
echo "wrote $here/viewer.min.js"
