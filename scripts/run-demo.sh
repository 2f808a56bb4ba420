#!/usr/bin/env bash
# The main job: installs what it needs, builds, and renders the built-in phantom as a short
# C-arm sweep (RAO 40 -> LAO 40) to out/demo_NNN.png with JSON sidecars. Until fluorod exists
# (its own issue) this is what Fluoro does end to end.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh
bash scripts/build.sh
mkdir -p out
./build/cli/fluoro render --phantom --dims 256x256x256 --method raymarch \
  --detector-size 400x400 --detector-pixels 512x512 --sweep -40:40:9 --out out/demo.png
echo "demo: frames in $(pwd)/out (demo_000.png ... demo_008.png, each with a .json sidecar)"
