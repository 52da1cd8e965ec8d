"""Latency of `vibc serve` as a user sees it, and its memory over many
re-simulations (BENCHMARKS.md, "vibc serve").

    python bench/serve_latency.py URL PID GAUGE V1 V2 [ROUNDS]

In the browser (Debian's Chromium driven by Playwright), GAUGE's number box
is set alternately to V1 and V2, ROUNDS times (default 40); each time the
page measures from the request leaving it to the plot redrawn
(`vibc.lastLatency`), and the median is printed. Then the server (process
PID) is asked for 1,000 more simulations over HTTP, and its resident memory
(VmRSS) after 100 and after 1,000 of them is printed.
"""

import json
import statistics
import sys
import tempfile
import urllib.request

from playwright.sync_api import sync_playwright

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-quic",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def rss_kib(pid):
    with open(f"/proc/{pid}/status") as f:
        return next(int(l.split()[1]) for l in f if l.startswith("VmRSS:"))


def main():
    url, pid, gauge, v1, v2 = sys.argv[1], int(sys.argv[2]), sys.argv[3], float(sys.argv[4]), float(sys.argv[5])
    rounds = int(sys.argv[6]) if len(sys.argv) > 6 else 40
    with tempfile.TemporaryDirectory() as profile, sync_playwright() as p:
        b = p.chromium.launch_persistent_context(profile, executable_path="/usr/bin/chromium", args=FLAGS,
                                                 viewport={"width": 1400, "height": 860})
        page = b.new_page()
        page.goto(url)
        page.wait_for_function("window.vibc && vibc.run")
        box = page.get_by_label(f"{gauge} value", exact=True)
        times = []
        for i in range(rounds):
            v = v1 if i % 2 else v2
            box.fill(str(v))
            box.press("Enter")
            page.wait_for_function(f"vibc.run && vibc.run.sent[{json.dumps(gauge)}] === {v} && vibc.lastDrawn === vibc.run")
            times.append(page.evaluate("vibc.lastLatency"))
        b.close()
    print(f"page latency, request to plot redrawn: median {statistics.median(times):.1f} ms "
          f"(min {min(times):.1f}, max {max(times):.1f}, {rounds} rounds)")
    body = json.dumps({"set": {gauge: v1}}).encode()
    rss = {}
    for n in range(1, 1001):
        req = urllib.request.Request(url + "api/simulate", data=body, headers={"Content-Type": "application/json"})
        urllib.request.urlopen(req).read()
        if n in (100, 1000):
            rss[n] = rss_kib(pid)
    print(f"server memory (VmRSS): {rss[100] / 1024:.1f} MiB after 100 re-simulations, {rss[1000] / 1024:.1f} MiB after 1000")


if __name__ == "__main__":
    main()
