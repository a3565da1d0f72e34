#!/usr/bin/env bash
# Regenerates the README's picture: the default scenario flown by `rig sim`, its position plot
# copied to docs/images/. Run from anywhere; builds rig in release first.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --bin rig
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
target/release/rig sim --out "$out/run" >/dev/null
mkdir -p docs/images
cp "$out/run/position.png" docs/images/default-position.png
cp "$out/run/rotors.png" docs/images/default-rotors.png
echo "docs/images/default-position.png, docs/images/default-rotors.png rewritten"
