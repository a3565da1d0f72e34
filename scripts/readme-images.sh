#!/usr/bin/env bash
# Regenerates the README's pictures: the default scenario flown by `rig sim`, its position plot
# copied to docs/images/; with `--viewer APP` (a Lichtblick web build, docs/foxglove.md) also the
# run opened in that viewer by scripts/viewer-check.sh (headless Chromium). Run from anywhere;
# builds rig in release first.
set -euo pipefail
cd "$(dirname "$0")/.."
app=""
if [[ "${1:-}" == "--viewer" ]]; then
    app="${2:?--viewer needs the Lichtblick web app folder}"
fi
cargo build --release --bin rig
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
target/release/rig sim --out "$out/run" >/dev/null
mkdir -p docs/images
cp "$out/run/position.png" docs/images/default-position.png
cp "$out/run/rotors.png" docs/images/default-rotors.png
echo "docs/images/default-position.png, docs/images/default-rotors.png rewritten"
if [[ -n "$app" ]]; then
    scripts/viewer-check.sh --app "$app" --wait 30 "$out/run" >/dev/null
    cp "$out/run/viewer-check/layout.png" docs/images/default-in-lichtblick.png
    echo "docs/images/default-in-lichtblick.png rewritten"
fi
