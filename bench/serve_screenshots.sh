#!/usr/bin/env bash
# Screenshots of every view of `vibc serve`, taken by the browser test's
# script (tests/browser/page.py) in Debian's Chromium: the seed's gauge
# model and the spring pendulum, each served on a free port.
#
#   bash bench/serve_screenshots.sh OUTDIR [VIBC]
#
# `make screenshots` writes the README's (docs/images); `make test` runs the
# same script with target/screenshots. Needs target/venv (made by the tests:
# cargo test --test cli serve::the_page).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:?OUTDIR}
vibc=${2:-target/debug/vibc}
mkdir -p "$out"
[ -x target/venv/bin/python ] || cargo test --test cli serve::the_page_in_a_browser
start() {
    local log
    log=$(mktemp)
    "$vibc" serve "$1" --port 0 > "$log" 2>/dev/null &
    PIDS+=($!)
    until grep -q 'vibc serve:' "$log"; do sleep 0.1; done
    grep -o 'http://[^ ]*' "$log"
    rm -f "$log"
}
PIDS=()
trap 'kill "${PIDS[@]}" 2>/dev/null || true' EXIT
seed=$(start examples/seed_gauges.vib)
pendulum=$(start examples/spring_pendulum.vib)
chain=$(start examples/mass_chain.vib)
# The script edits this copy, to see the page offer a reload.
copy=$(mktemp -d)
cp examples/seed_gauges.vib "$copy/"
reload=$(start "$copy/seed_gauges.vib")
shots=$(mktemp -d)
target/venv/bin/python tests/browser/page.py "$seed" "$pendulum" "$chain" "$reload" "$copy/seed_gauges.vib" "$shots"
rm -r "$copy"
for f in "$shots"/*.png; do mv "$f" "$out/serve-$(basename "$f")"; done
rmdir "$shots"
ls "$out"/serve-*.png
