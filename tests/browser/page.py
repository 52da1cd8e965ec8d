"""vibc serve's page in a real browser: Debian's Chromium, driven by
Playwright (from PyPI, in the project's one virtual environment; no browser
download). What is checked is what the page draws — the hover readout of
the time plot, the modes table, the animation's canvas — against closed
forms derived here and the geometry of the mechanism, not the API's reply.

    python page.py SEED_URL PENDULUM_URL CHAIN_URL RELOAD_URL RELOAD_FILE OUTDIR

SEED_URL serves examples/seed_gauges.vib, PENDULUM_URL
examples/spring_pendulum.vib, CHAIN_URL examples/mass_chain.vib, and
RELOAD_URL a copy of examples/seed_gauges.vib at RELOAD_FILE, which this
script edits. Screenshots of every view go to OUTDIR (target/... under
`make test`; `make screenshots` writes the README's).
Exits 1 with the failed check's message.
"""

import math
import sys
import tempfile
import time

from playwright.sync_api import sync_playwright

CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-quic",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]


def seed_response(k, c, x0, v0, m=1.0, f0=10.0, w=2.0):
    """x(t) of m x'' + c x' + k x = F0 cos(w t), x(0) = x0, x'(0) = v0
    (underdamped): the particular solution X cos(w t - theta) plus the
    decaying homogeneous one fitted to the initial conditions."""
    wn = math.sqrt(k / m)
    zeta = c / (2 * math.sqrt(k * m))
    wd = wn * math.sqrt(1 - zeta * zeta)
    X = f0 / math.hypot(k - m * w * w, c * w)
    theta = math.atan2(c * w, k - m * w * w)
    a = x0 - X * math.cos(theta)
    b = (v0 - X * w * math.sin(theta) + zeta * wn * a) / wd
    return lambda t: X * math.cos(w * t - theta) + math.exp(-zeta * wn * t) * (a * math.cos(wd * t) + b * math.sin(wd * t))


def check(cond, message):
    if not cond:
        raise AssertionError(message)


def wait(page, js, what, timeout=60_000):
    try:
        page.wait_for_function(js, timeout=timeout)
    except Exception as e:  # a timeout: say what did not happen
        raise AssertionError(f"the page never got there: {what} ({e})")


def hover_readout(page, t):
    """Hovers the time plot at time t; returns (t drawn, {name: value})."""
    p = page.evaluate(f"vibc.timePlot.clientPointOf({t})")
    page.mouse.move(p["x"], p["y"])
    ro = page.locator("#time-readout")
    return float(ro.get_attribute("data-x")), dict(page.evaluate("JSON.parse(document.getElementById('time-readout').dataset.values)")), ro.inner_text()


def seed_page(page, out):
    wait(page, "window.vibc && vibc.run", "the first simulation is drawn")
    page.screenshot(path=f"{out}/time.png")
    # Move the k gauge with the keyboard, as a user does with a slider.
    slider = page.get_by_role("slider", name="k", exact=True)
    slider.focus()
    for _ in range(40):
        page.keyboard.press("ArrowRight")
    box = page.get_by_label("k value", exact=True)
    k = float(box.input_value())
    check(k > 16.5, f"the k gauge did not move (it shows {k})")
    wait(page, f"vibc.run && vibc.run.sent.k === {k}", f"the plot is redrawn for k = {k}")
    exact, before = seed_response(k, 0.4, 0.5, 0.0), seed_response(16.0, 0.4, 0.5, 0.0)
    for t in (1.3, 3.0, 7.7):
        td, values, text = hover_readout(page, t)
        x = values["mass.s"]
        check(abs(td - t) < 0.02, f"the readout is at t = {td}, not near {t}")
        check(abs(x - exact(td)) < 1e-4, f"at t = {td} the plot shows mass.s = {x}; the closed form for k = {k} gives {exact(td)}")
        check(abs(before(td) - exact(td)) > 1e-3, f"k = {k} and k = 16 give the same x({td}): a useless check")
        check("mass.s = " in text, f"the readout does not name mass.s: {text}")
    print(f"ok: the k gauge moved to {k}; the drawn response follows the closed form")
    # The downloads, made in the browser from what is shown.
    files = {}
    for kind in ("csv", "svg", "png"):
        with page.expect_download() as d:
            page.click(f"[data-export='time:{kind}']")
        check(d.value.suggested_filename == f"SeedGauges-time.{kind}", f"the {kind} download is called {d.value.suggested_filename}")
        with open(d.value.path(), "rb") as f:
            files[kind] = f.read()
    lines = files["csv"].decode().splitlines()
    header = [h.strip('"') for h in lines[0].split(",")]
    col = header.index("mass.s (m)")
    rows = [[float(x) if x else None for x in l.split(",")] for l in lines[1:]]
    row = min(rows, key=lambda r: abs(r[0] - 3.0))
    check(abs(row[col] - exact(row[0])) < 1e-4, f"the CSV has mass.s({row[0]}) = {row[col]}; the closed form gives {exact(row[0])}")
    check(files["svg"].startswith(b"<svg") and files["svg"].count(b"<path") >= 2, "the SVG download has no curves")
    check(files["png"][:8] == b"\x89PNG\r\n\x1a\n", "the PNG download is not a PNG")
    print(f"ok: CSV ({len(rows)} rows, mass.s on the closed form), SVG and PNG downloads")
    # The previous run is overlaid, dashed.
    check(page.evaluate("vibc.timePlot.drawn.some((s) => s.dashed)"), "the previous run is not overlaid")
    # A bad value in a number box is refused with a message.
    for typed, expected in (("abc", "is not a number"), ("-5", "at least 1")):
        box.fill(typed)
        box.press("Enter")
        message = page.locator(".gauge[data-name='k'] .gauge-error").inner_text()
        check(expected in message, f"typing {typed!r} gave the message {message!r}")
        check(page.evaluate("vibc.changed.k") == k, f"typing {typed!r} changed k")
    print("ok: invalid values are refused with a message")
    page.screenshot(path=f"{out}/invalid-value.png")
    # The modes view: ω_n = sqrt(k/m), as drawn in the table.
    page.click("#tabs button[data-view=modes]")
    wait(page, "document.querySelectorAll('#modes-table tbody tr td').length >= 6", "the modes table is filled")
    wn = float(page.locator("#modes-table tbody tr").first.locator("td").nth(1).inner_text())
    check(abs(wn - math.sqrt(k)) < 1e-5 * math.sqrt(k), f"the modes view shows ω_n = {wn}; sqrt(k/m) = {math.sqrt(k)}")
    print(f"ok: the modes view shows ω_n = {wn} = sqrt({k}/1)")
    time.sleep(0.5)
    page.screenshot(path=f"{out}/modes.png")
    # The normalized amplitude ratio, for ζ = 0.05 … 1 at k = 16 (c = 8ζ).
    box.fill("16")
    box.press("Enter")
    page.click("#tabs button[data-view=freq]")
    page.check("#freq-norm")
    page.select_option("#norm-param", "c")
    page.fill("#norm-values", "0.4, 0.8, 1.6, 4, 8")
    page.press("#norm-values", "Enter")
    wait(page, "vibc.freqPlot.drawn && vibc.freqPlot.drawn.length === 5", "five normalized curves are drawn")
    peak = page.evaluate("Math.max(...vibc.freqPlot.drawn[0].y.filter((y) => y !== null))")
    zeta = 0.05
    exact_peak = 1 / (2 * zeta * math.sqrt(1 - zeta * zeta))
    check(abs(peak - exact_peak) < 0.02 * exact_peak, f"the ζ = 0.05 curve peaks at {peak}; 1/(2ζ√(1−ζ²)) = {exact_peak}")
    print(f"ok: the normalized view peaks at {peak:.4f} for ζ = 0.05 (exact {exact_peak:.4f})")
    page.screenshot(path=f"{out}/frequency-normalized.png")
    page.uncheck("#freq-norm")
    wait(page, "vibc.freqPlot.drawn && vibc.freqPlot.drawn.length === 2", "the Bode plot is drawn")
    # |x/F| = 1/|k − mω² + jcω| at k = 16, c = 0.4, m = 1, as drawn; then in
    # dB, then against f in Hz.
    linear = page.evaluate("[vibc.freqPlot.drawn[0].x, vibc.freqPlot.drawn[0].y]")
    for w, g in list(zip(*linear))[::40]:
        exact = 1 / math.hypot(16 - w * w, 0.4 * w)
        check(abs(g - exact) < 1e-9 + 1e-6 * exact, f"the Bode plot shows |G({w})| = {g}, the closed form {exact}")
    page.check("#freq-db")
    wait(page, "vibc.freqPlot.opts && vibc.freqPlot.drawn[0].y[0] < 0", "the magnitude in dB")
    page.check("#freq-hz")
    wait(page, "vibc.freqPlot.opts.xlabel === 'f (Hz)'", "the frequency in Hz")
    db = page.evaluate("[vibc.freqPlot.drawn[0].x, vibc.freqPlot.drawn[0].y]")
    for (w, g), (f, d) in list(zip(zip(*linear), zip(*db)))[::40]:
        check(abs(d - 20 * math.log10(g)) < 1e-9 and abs(f - w / (2 * math.pi)) < 1e-12, f"dB/Hz: ({f}, {d}) for ({w}, {g})")
    print("ok: the Bode plot follows 1/|k − mω² + jcω|, in dB and against Hz too")
    page.screenshot(path=f"{out}/frequency.png")
    page.uncheck("#freq-db")
    page.uncheck("#freq-hz")


def pendulum_page(page, out):
    wait(page, "window.vibc && vibc.run", "the pendulum's first simulation")
    page.click("#tabs button[data-view=anim]")
    page.click("#play")
    wait(page, "vibc.animation.t > 0.6", "the animation plays")
    page.click("#play")  # pause

    def drawn_body():
        body = page.evaluate("vibc.animation.drawn.find((p) => p.kind === 'body')")
        check(body is not None, "no body is drawn")
        t = page.evaluate("vibc.run.time[vibc.animation.index(vibc.animation.t)]")
        phi = page.evaluate("vibc.run.series['revolute.phi'][vibc.animation.index(vibc.animation.t)]")
        x, y = body["points"][0]
        # What is on the canvas there: the body's colour.
        px = page.evaluate(f"""(() => {{
            const [u, v] = vibc.animation.toPixel({x}, {y});
            const c = document.getElementById('anim-canvas'), d = window.devicePixelRatio || 1;
            return Array.from(c.getContext('2d').getImageData(Math.round(u * d), Math.round(v * d), 1, 1).data);
        }})()""")
        return t, phi, x, y, px

    seen = []
    for where in (None, 150, 600):
        if where is not None:
            page.evaluate(f"(() => {{ const s = document.getElementById('scrub'); s.value = '{where}'; s.dispatchEvent(new Event('input')); }})()")
        t, phi, x, y, px = drawn_body()
        # On the simulated path: a rigid 0.5 m rod from the pivot at the
        # origin, at the joint's angle from the downward vertical.
        check(abs(math.hypot(x, y) - 0.5) < 1e-6, f"t = {t}: the body is drawn {math.hypot(x, y)} m from the pivot, not 0.5 m")
        check(abs(x - 0.5 * math.sin(phi)) < 1e-6 and abs(y + 0.5 * math.cos(phi)) < 1e-6,
              f"t = {t}: the body is drawn at ({x}, {y}), but the joint angle {phi} puts it at ({0.5 * math.sin(phi)}, {-0.5 * math.cos(phi)})")
        check(px[:3] == [31, 119, 180], f"t = {t}: the canvas at the body's position is {px}, not the body's colour")
        seen.append((t, x, y))
    moved = max(math.hypot(a[1] - b[1], a[2] - b[2]) for a in seen for b in seen)
    check(moved > 0.01, f"the body does not move: {seen}")
    print(f"ok: the pendulum's body is drawn on the simulated path at t = {', '.join(f'{s[0]:.3f}' for s in seen)}")
    page.screenshot(path=f"{out}/animation.png")


def chain_page(page, out):
    """A structural gauge recompiles; the 2-mass chain's modes are drawn
    as the closed form says: k = 1000 N/m, m = 1 kg, stiffness matrix
    k [[2, -1], [-1, 1]], so ω² = k (3 ∓ √5)/2 and, in the first mode, the
    second mass moves (1 + √5)/2 times as far as the first."""
    wait(page, "window.vibc && vibc.run", "the chain's first simulation")
    box = page.get_by_label("N value", exact=True)
    box.fill("2")
    box.press("Enter")
    wait(page, "vibc.info.set.includes('N=2') && vibc.run", "the chain recompiled with N = 2")
    check("(N=2)" in page.locator("#source").inner_text(), "the page does not say it was compiled with N = 2")
    page.click("#tabs button[data-view=modes]")
    wait(page, "document.querySelectorAll('#modes-table tbody tr').length === 2", "two modes are listed")
    k = 1000.0
    for row, exact in ((0, math.sqrt(k * (3 - math.sqrt(5)) / 2)), (1, math.sqrt(k * (3 + math.sqrt(5)) / 2))):
        wn = float(page.locator("#modes-table tbody tr").nth(row).locator("td").nth(1).inner_text())
        check(abs(wn - exact) < 1e-5 * exact, f"mode {row + 1}: the table shows ω_n = {wn}, the closed form {exact}")
    wait(page, "vibc.modeDrawn && Math.abs(vibc.modeDrawn.find((p) => p.name === 'm[1]').offset) > 0.2", "the first mode swings")
    drawn = {p["name"]: p["offset"] for p in page.evaluate("vibc.modeDrawn")}
    ratio = drawn["m[2]"] / drawn["m[1]"]
    golden = (1 + math.sqrt(5)) / 2
    check(abs(ratio - golden) < 1e-4, f"the first mode is drawn with m[2]/m[1] = {ratio}, not (1 + √5)/2 = {golden}")
    check(drawn["wall"] == 0, "the wall moves")
    print(f"ok: N = 2 recompiled; modes ω_n as the closed form; the first mode drawn with m[2]/m[1] = {ratio:.6f}")
    page.screenshot(path=f"{out}/modes-chain.png")


def reload_page(page, path):
    """The model's file changes on disk: the page offers to reload, keeps
    what the user set, and draws the new model's response."""
    wait(page, "window.vibc && vibc.run", "the copy's first simulation")
    box = page.get_by_label("k value", exact=True)
    box.fill("30")
    box.press("Enter")
    wait(page, "vibc.run && vibc.run.sent.k === 30", "the run with k = 30")
    with open(path) as f:
        text = f.read()
    old = 'min = 0, max = 20) = 0.4'
    check(old in text, "the model's damping declaration is not where the test expects it")
    with open(path, "w") as f:
        f.write(text.replace(old, 'min = 0, max = 20) = 1.2'))
    wait(page, "!document.getElementById('banner').hidden", "the page offers to reload")
    page.click("#reload")
    wait(page, "vibc.info.parameters.find((p) => p.name === 'c').value === 1.2 && vibc.run && vibc.run.sent.k === 30",
         "the reloaded model runs with the user's k")
    check(page.get_by_label("k value", exact=True).input_value() == "30", "the k gauge lost the user's value")
    check(page.get_by_label("c value", exact=True).input_value() == "1.2", "the c gauge does not show the new default")
    exact = seed_response(30.0, 1.2, 0.5, 0.0)
    td, values, _ = hover_readout(page, 2.5)
    check(abs(values["mass.s"] - exact(td)) < 1e-4, f"after the reload mass.s({td}) = {values['mass.s']}, the closed form {exact(td)}")
    print("ok: a changed file is offered for reload; the user's k is kept and the new c drawn")
    # A run that fails says why, with the command line's text, and the
    # last good plot stays.
    with open(path) as f:
        text = f.read()
    with open(path, "w") as f:
        f.write(text.replace("equation\n", 'equation\n  assert(time < 1, "the test stops the run at t = 1");\n', 1))
    wait(page, "!document.getElementById('banner').hidden", "the page offers to reload again")
    page.click("#reload")
    wait(page, "!document.getElementById('error').hidden", "the failed run's error is shown")
    error = page.locator("#error-text").inner_text()
    check("error[E0507]" in error and "the test stops the run at t = 1" in error and "seed_gauges.vib:" in error,
          f"the page shows: {error}")
    td, values, _ = hover_readout(page, 2.5)
    check(abs(values["mass.s"] - exact(td)) < 1e-4, "the last good plot was not kept")
    print("ok: a failed run's error is shown as the command line prints it; the last good plot stays")


def main():
    seed_url, pendulum_url, chain_url, reload_url, reload_file, out = sys.argv[1:7]
    with tempfile.TemporaryDirectory() as profile, sync_playwright() as p:
        browser = p.chromium.launch_persistent_context(
            profile, executable_path=CHROMIUM, args=FLAGS, viewport={"width": 1400, "height": 860})
        errors = []
        try:
            pages = ((seed_url, seed_page), (pendulum_url, pendulum_page), (chain_url, chain_page),
                     (reload_url, lambda page, out: reload_page(page, reload_file)))
            for url, test in pages:
                page = browser.new_page()
                page.on("pageerror", lambda e: errors.append(str(e)))
                page.goto(url)
                test(page, out)
                check(not errors, f"the page raised: {errors}")
        except AssertionError as e:
            print(f"FAILED: {e}")
            return 1
        finally:
            browser.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
