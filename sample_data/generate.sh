#!/usr/bin/env bash
# Regenerate every recording in sample_data/ (byte-identical for the same lmaps version).
# Usage: sample_data/generate.sh [OUTPUT_DIR]   (default: the folder of this script)
# LMAPS=/path/to/lmaps overrides the command (default: lmaps on PATH).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
out="${1:-$here}"
lmaps="${LMAPS:-lmaps}"
mkdir -p "$out"
"$lmaps" synth milling --path raster   --seed 1 --config "$here/configs/milling-raster.toml"   -o "$out/milling-raster"
"$lmaps" synth milling --path brownian --seed 5 --config "$here/configs/milling-brownian.toml" -o "$out/milling-brownian"
"$lmaps" synth pivot      --seed 3 -o "$out/pivot"
"$lmaps" synth compliance --seed 4 -o "$out/compliance"
