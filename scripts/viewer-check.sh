#!/usr/bin/env bash
# Opens a rig run in a real viewer (a Lichtblick web build, in headless Chromium) and takes
# screenshots of the whole layout and of every panel alone, printing the alerts, notifications and
# panel errors the app shows. Outside CI: it needs a Lichtblick web app built beforehand
# (docs/foxglove.md says how to get one) and Debian's `chromium`; it installs `playwright-core`
# itself, into target/viewer-check/ (no browser download).
#
#   scripts/viewer-check.sh --app DIR RUN_DIR              # RUN_DIR holds run.mcap and layout.json
#   scripts/viewer-check.sh --app DIR --live ws://127.0.0.1:8765 --layout FILE
#
# Options: --out DIR (screenshots; default RUN_DIR/viewer-check, or target/viewer-check/live),
# --layout FILE (default RUN_DIR/layout.json), --at FRACTION (where in the log to open, default
# 0.5), --wait S (seconds each page gets to load and draw, default 20). LICHTBLICK_APP may stand
# for --app, CHROMIUM for the browser (default /usr/bin/chromium).
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
app="${LICHTBLICK_APP:-}"
run="" live="" layout="" out="" at="0.5" wait="20"
while [[ $# -gt 0 ]]; do
    case "$1" in
        --app) app="$2"; shift 2 ;;
        --live) live="$2"; shift 2 ;;
        --layout) layout="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        --at) at="$2"; shift 2 ;;
        --wait) wait="$2"; shift 2 ;;
        -h|--help) sed -n '2,17p' "$0"; exit 0 ;;
        -*) echo "viewer-check: unknown option $1 (see --help)" >&2; exit 2 ;;
        *) run="$1"; shift ;;
    esac
done

die() { echo "viewer-check: $*" >&2; exit 2; }
[[ -n "$app" ]] || die "give the built Lichtblick web app with --app DIR (or LICHTBLICK_APP); docs/foxglove.md says how to build one"
[[ -f "$app/index.html" ]] || die "$app has no index.html: is it the output folder of Lichtblick's web build?"
if [[ -n "$live" ]]; then
    [[ -z "$run" ]] || die "give either a run folder or --live, not both"
    [[ "$live" == ws://127.0.0.1:* || "$live" == ws://localhost:* ]] || die "--live joins a run on this host only (ws://127.0.0.1:PORT)"
    [[ -n "$layout" ]] || layout="$repo/layouts/rig-live.json"
    [[ -n "$out" ]] || out="$repo/target/viewer-check/live"
else
    [[ -n "$run" ]] || die "give a run folder (with run.mcap and layout.json) or --live ws://127.0.0.1:PORT"
    [[ -f "$run/run.mcap" ]] || die "$run has no run.mcap"
    [[ -n "$layout" ]] || layout="$run/layout.json"
    [[ -n "$out" ]] || out="$run/viewer-check"
fi
[[ -f "$layout" ]] || die "no layout at $layout (write one with \`rig layout $run/run.mcap\`, or give --layout)"
browser="${CHROMIUM:-/usr/bin/chromium}"
[[ -x "$browser" ]] || die "no Chromium at $browser: install Debian's package (apt-get install chromium) or set CHROMIUM"
command -v node >/dev/null || die "needs Node.js (node) on the PATH"

tools="$repo/target/viewer-check"
if [[ ! -d "$tools/node_modules/playwright-core" ]]; then
    mkdir -p "$tools"
    echo "viewer-check: installing playwright-core into $tools" >&2
    PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 npm install --silent --no-save --prefix "$tools" playwright-core@1 >&2
fi

source_args=(--run "$run")
[[ -z "$live" ]] || source_args=(--live "$live")
# ES modules resolve packages from their own folder: run a copy beside node_modules.
cp "$repo/scripts/viewer-check/check.mjs" "$tools/check.mjs"
CHROMIUM="$browser" exec node "$tools/check.mjs" --app "$app" --layout "$layout" --out "$out" --at "$at" --wait "$wait" \
    "${source_args[@]}"
