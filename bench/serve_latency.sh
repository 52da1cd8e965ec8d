#!/usr/bin/env bash
# BENCHMARKS.md, "vibc serve": the page's latency (request to plot redrawn,
# measured in Debian's Chromium) and the server's memory over 1,000
# re-simulations, for the seed's Example 1 and the spring pendulum.
#
#   bash bench/serve_latency.sh        (builds the release binary first)
#
# Needs target/venv (the tests make it: cargo test --test cli serve::the_page).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
PIDS=()
trap 'kill "${PIDS[@]}" 2>/dev/null || true' EXIT
serve() {
    local log
    log=$(mktemp)
    target/release/vibc serve "$1" --port 0 > "$log" 2>/dev/null &
    PIDS+=($!)
    until grep -q 'vibc serve:' "$log"; do sleep 0.1; done
    URL=$(grep -o 'http://[^ ]*' "$log")
    PID=$!
    rm -f "$log"
}
serve examples/spring_mass_damper.vib
echo "Example 1 (examples/spring_mass_damper.vib), gauge springDamper.c:"
target/venv/bin/python bench/serve_latency.py "$URL" "$PID" springDamper.c 1000 1200 40
serve examples/spring_pendulum.vib
echo "Example 2 (examples/spring_pendulum.vib, 10 s), gauge k:"
target/venv/bin/python bench/serve_latency.py "$URL" "$PID" k 20 25 40
