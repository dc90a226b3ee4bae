#!/usr/bin/env python3
"""The browser UI driven by a scripted, careless user in a real headless browser.

Playwright for Python drives Debian's chromium (scripts/setup-system.sh installs it,
scripts/setup-venv.sh installs Playwright; `playwright install` cannot download
browsers here). It starts `grasp run config/grasp-ui.toml` on a bus prefix of its own,
opens the page the UI prints, and checks, in order: both views show the scene and keep
updating; a second page is view-only; hostile and malformed messages (wrong types,
NaN, huge arrays, an oversized jog, a foreign Origin) are each refused with a message
and move nothing; a jog turns the left pan unit; a first try with the left outline
dragged and the right one proposed along the epipolar lines is interrupted by closing
the controlling page once the arm moves (the arm must hold, the spec dropped); then,
on a new page, a box wire-frame's corners dragged
with real mouse events onto the box's top face in both images (the true corners from
the scene and the true head at the jogged joints, each moved up to 3 px to play a
careless user); an edge picked; Grasp; the run ends in success on the truth (grasp
point within 5 mm, approach within 3 deg of the face's normal, fingers within 5 deg of
across the edge, gripper closed). Screenshots of the key steps go to OUT.

usage: ui_browser_test.py BIN_DIR [--out DIR]
"""
import argparse
import json
import os
import random
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from playwright.sync_api import sync_playwright

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = "/usr/bin/chromium"


def fail(msg, run=None):
    print(f"ui browser test: FAILED: {msg}", file=sys.stderr)
    if run is not None:
        print("---- grasp run output (last 60 lines) ----", file=sys.stderr)
        print("\n".join(run.lines[-60:]), file=sys.stderr)
    sys.exit(1)


class Run:
    """`grasp run` with its output read all along."""

    def __init__(self, args):
        self.p = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines = []
        self.t = threading.Thread(target=self._read, daemon=True)
        self.t.start()

    def _read(self):
        for line in self.p.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_line(self, pattern, timeout):
        end = time.monotonic() + timeout
        rx = re.compile(pattern)
        while time.monotonic() < end:
            for l in list(self.lines):
                m = rx.search(l)
                if m:
                    return m
            if self.p.poll() is not None:
                break
            time.sleep(0.05)
        fail(f"no line matching {pattern!r} within {timeout} s", self)


def foreign_origin_refused(url):
    """A websocket upgrade from another origin gets 403, before any message."""
    host, port = re.match(r"http://([^:/]+):(\d+)/", url).groups()
    s = socket.create_connection((host, int(port)), timeout=5)
    s.sendall(
        (
            f"GET /ws HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
            "Origin: http://evil.example\r\n\r\n"
        ).encode()
    )
    reply = s.recv(4096).decode(errors="replace")
    s.close()
    return reply.split("\r\n")[0], reply


def true_corners(bin_dir, joints_rad):
    out = subprocess.run(
        [
            str(bin_dir / "grasp"),
            "scene-corners",
            "--scene",
            "config/scenes/box.toml",
            "--camera-config",
            "config/camera.toml",
            "--joints",
            ",".join(f"{j:.9f}" for j in joints_rad),
            "--face",
            "top",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout)


def drag_outline(page, k, corners, rng):
    """Each corner of image k's wire-frame dragged with the mouse onto `corners`, up to
    3 px off each (a careless user)."""
    box = page.locator("canvas").nth(k).bounding_box()
    for i in range(4):
        cur = page.evaluate(f"sg.outlines[{k}][{i}]")
        tx, ty = corners[i]
        tx += rng.uniform(-3, 3)
        ty += rng.uniform(-3, 3)
        page.mouse.move(box["x"] + cur[0] + 0.5, box["y"] + cur[1] + 0.5)
        page.mouse.down()
        page.mouse.move(box["x"] + tx + 0.5, box["y"] + ty + 0.5, steps=6)
        page.mouse.up()


def pick_edge(page, run):
    """Edge 0 (corner 0 to 1) of the left outline, clicked in edge mode."""
    page.click("#edge")
    o = page.evaluate("sg.outlines[0]")
    box = page.locator("canvas").nth(0).bounding_box()
    mx, my = (o[0][0] + o[1][0]) / 2, (o[0][1] + o[1][1]) / 2
    page.mouse.click(box["x"] + mx + 0.5, box["y"] + my + 0.5)
    if page.evaluate("sg.edge") != 0:
        fail(f"edge pick gave {page.evaluate('sg.edge')}", run)


def wait_refined(page, run):
    wait_said(page, "sg.refined === true", 15_000, "the outline was never refined", run)


def wait_said(page, expr, timeout_ms, what, run):
    """Waits for `expr` on the page; if it never holds, the failure says what the page
    was told (every answer but the states) and the last state, not just a timeout."""
    try:
        page.wait_for_function(expr, timeout=timeout_ms)
    except Exception:
        fail(f"{what} within {timeout_ms / 1000:.0f} s; {page_said(page)}", run)


def page_said(page):
    """What the page was told (every answer but the states), its log as the user reads
    it, and its last state."""
    said = page.evaluate("sg.messages.filter(m => m.type !== 'state')")
    shown = page.evaluate("document.getElementById('log').innerText")
    state = page.evaluate("sg.state")
    return f"the page was told {said}; its log shows {shown!r}; its last state {state}"


def grasp_sent(page, run):
    """Grasp clicked until a spec goes out: a user who sees nothing happen clicks again.
    A second click is a finding, printed with what the page said (the CI run on 92d2f6e
    waited 15 s for the first click's spec and said nothing of why; not seen since)."""
    for attempt in range(2):
        t0 = time.monotonic()
        page.click("#grasp")
        try:
            page.wait_for_function("sg.sentSpec != null", timeout=15_000)
            print(f"grasp spec sent {time.monotonic() - t0:.2f} s after the click")
            return
        except Exception:
            if attempt == 1:
                fail(f"no grasp spec was sent after two clicks; {page_said(page)}", run)
            print(f"WARNING: no grasp spec 15 s after the click, clicking again; {page_said(page)}")


def open_controlling(browser, url, run):
    page = browser.new_page(viewport={"width": 1340, "height": 900})
    page.goto(url)
    page.wait_for_function("window.sg && sg.role !== null", timeout=30_000)
    if page.evaluate("sg.role") != "control":
        fail(f"the page got role {page.evaluate('sg.role')!r}, not control", run)
    page.wait_for_function("sg.frames[0] > 3 && sg.frames[1] > 3", timeout=60_000)
    return page


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("bin_dir")
    ap.add_argument("--out", default=str(ROOT / "target/ui-test"))
    a = ap.parse_args()
    bin_dir = Path(a.bin_dir).resolve()
    if not os.access(CHROMIUM, os.X_OK):
        fail(f"no browser at {CHROMIUM}: scripts/setup-system.sh installs Debian's chromium (as root)")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = out / "summary.json"
    if summary.exists():
        summary.unlink()
    ui_cfg = out / "ui.toml"
    ui_cfg.write_text(
        'listen = "127.0.0.1:0"\n'
        f'head_config = "{ROOT / "config/reconstructor.toml"}"\n'
        "view_fps = 15.0\njpeg_quality = 80\njog_step_deg = 2.0\n"
    )
    prefix = f"sgui{os.getpid()}_"
    run = Run(
        [
            str(bin_dir / "grasp"),
            "run",
            "config/grasp-ui.toml",
            "--bus-prefix",
            prefix,
            "--summary",
            str(summary),
            "--var",
            f"ui_config={ui_cfg}",
        ]
    )
    try:
        test(run, bin_dir, out, summary)
    finally:
        if run.p.poll() is None:
            run.p.terminate()
            try:
                run.p.wait(20)
            except subprocess.TimeoutExpired:
                run.p.kill()


def test(run, bin_dir, out, summary):
    url = run.wait_line(r"ui: open (http://\S+)", 90).group(1)
    print(f"ui at {url}")
    rng = random.Random(18)
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"], headless=True)
        print(f"browser: chromium {browser.version}")
        page = browser.new_page(viewport={"width": 1340, "height": 900})
        session_opened = time.monotonic()
        page.goto(url)
        page.wait_for_function("window.sg && sg.role === 'control'", timeout=30_000)
        page.wait_for_function("sg.frames[0] > 3 && sg.frames[1] > 3", timeout=60_000)
        page.screenshot(path=str(out / "01-views.png"))
        # Not blank: the pixels of each view vary like a scene, not a flat fill.
        for k in (0, 1):
            std = page.evaluate(
                """k => { const c = document.querySelectorAll('canvas')[k].getContext('2d');
                    const d = c.getImageData(0, 0, 640, 480).data; let s = 0, s2 = 0, n = 0;
                    for (let i = 0; i < d.length; i += 4 * 37) { const g = d[i] + d[i+1] + d[i+2]; s += g; s2 += g*g; n++; }
                    return Math.sqrt(s2 / n - (s / n) ** 2); }""",
                k,
            )
            if std < 20:
                fail(f"view {k} looks blank (pixel std {std:.1})", run)
        n0 = page.evaluate("sg.frames.slice()")
        page.wait_for_timeout(3000)
        n1 = page.evaluate("sg.frames.slice()")
        rates = [(b - a) / 3.0 for a, b in zip(n0, n1)]
        print(f"views: {rates[0]:.1f} and {rates[1]:.1f} frames per second over 3 s")
        # 15 a second each is the UI's rate (config view_fps); on a 2-core machine that
        # also runs the simulator, the pipeline and this browser, 13-15 arrive (the JPEG
        # encoding competes for the cores: docs/benchmarks.md "Browser UI"). That rate
        # is a benchmark figure, printed above; what this test asks is that both views
        # are live, which a shared, loaded CI machine cannot take away (a clean-clone
        # run on 2026-12-22 saw 8.3 and 8.0 while other tests ran beside it).
        if min(rates) < 1:
            fail(f"the views are not live: {rates} frames/s (the UI sends 15 each)", run)

        # A second page only views.
        other = browser.new_page()
        other.goto(url)
        other.wait_for_function("window.sg && sg.role !== null", timeout=30_000)
        role = other.evaluate("sg.role")
        if role != "view":
            fail(f"a second page got role {role!r}, not view", run)
        other.evaluate(
            """() => sg.raw(JSON.stringify({type: 'grasp', left: [[300,250],[340,250],[340,270]],
                 right: [[260,250],[300,250],[300,270]], edge: 0}))"""
        )
        other.wait_for_function("sg.messages.some(m => m.type === 'error' && m.message.includes('view-only'))", timeout=10_000)
        print("second page: view-only, its grasp refused")

        # Hostile and malformed messages from the controlling page.
        # Each with what its refusal must say.
        hostile = [
            ('{"type":"grasp","left":"x","right":[],"edge":0}', "invalid type"),
            ('{"type":"grasp","left":[[NaN,1],[2,2],[3,3]],"right":[[1,1],[2,2],[3,3]],"edge":0}', "bad message"),
            (json.dumps({"type": "check", "left": [[1, 1]] * 100_000, "right": [[1, 1]] * 100_000, "edge": 0}), "bytes refused"),
            ('{"type":"jog","camera":"left","pan_steps":1000000,"tilt_steps":0}', "at most 3"),
            ('{"type":"launch","target":"moon"}', "unknown variant `launch`"),
            ('{"type":"grasp","left":[[1,1],[50,1],[50,50],[1,50]],"right":[[1,1],[50,1],[50,50],[1,9000]],"edge":0}', "outside the 640 x 480 image"),
        ]
        joints_before = page.evaluate("sg.state.joints_deg")
        before = page.evaluate("sg.messages.filter(m => m.type === 'error').length")
        for h, _ in hostile:
            page.evaluate("t => sg.raw(t)", h)
        page.wait_for_function(
            f"sg.messages.filter(m => m.type === 'error').length >= {before + len(hostile)}", timeout=15_000
        )
        errors = page.evaluate("sg.messages.filter(m => m.type === 'error').map(m => m.message)")[before:]
        for (h, want), e in zip(hostile, errors):
            print(f"  refused {h[:60]!r}{'...' if len(h) > 60 else ''}: {e[:100]}")
            if want not in e:
                fail(f"{h[:60]!r} was refused with {e!r}, which does not say {want!r}", run)
        line, reply = foreign_origin_refused(url)
        if " 403 " not in line + " ":
            fail(f"a foreign Origin got {line!r}", run)
        print(f"  foreign origin: {line}")
        page.wait_for_timeout(500)
        st = page.evaluate("sg.state")
        if st["spec_seq"] != 0 or st["phase"] not in (None, "Acquire") or st["arm_moving"]:
            fail(f"the servo or the arm moved on a refused message: {st}", run)
        if max(abs(a - b) for a, b in zip(st["joints_deg"], joints_before)) > 1e-6:
            fail(f"the head moved on a refused jog: {joints_before} -> {st['joints_deg']}", run)

        # Jog the left pan unit one step and wait until the head has turned.
        j0 = page.evaluate("sg.state.joints_deg")
        page.click(".jog[data-camera=left] button[data-pan='1']")
        page.wait_for_function(
            f"sg.state.joints_deg && Math.abs(sg.state.joints_deg[0] - ({j0[0]} + 2)) < 0.05 && !sg.state.head_moving",
            timeout=15_000,
        )
        page.wait_for_timeout(300)  # a frame pair at the new joints on its way to the page
        joints = page.evaluate("sg.state.joints_deg")
        print(f"jogged: left pan {j0[0]:.2f} -> {joints[0]:.2f} deg")
        page.screenshot(path=str(out / "02-jogged.png"))

        truth = true_corners(bin_dir, [j * 3.141592653589793 / 180 for j in joints])

        # First try: the left outline dragged, the right one proposed along the epipolar
        # lines, Grasp, and the page closed once the arm moves: the arm must hold.
        page.click("#box")
        drag_outline(page, 0, truth["left"], rng)
        page.click("#propose")
        page.wait_for_function("sg.messages.some(m => m.type === 'proposed' || m.type === 'error' && m.message.includes('epipolar'))", timeout=15_000)
        proposed = page.evaluate("sg.outlines[1]")
        off = max(((p[0] - t[0]) ** 2 + (p[1] - t[1]) ** 2) ** 0.5 for p, t in zip(proposed, truth["right"]))
        print(f"right outline proposed from the left one: worst corner {off:.2f} px from the truth")
        if off > 2.0:
            fail(f"the proposed right outline is {off:.2f} px off the true corners", run)
        page.click("#check")
        wait_refined(page, run)
        pick_edge(page, run)
        grasp_sent(page, run)
        wait_said(page, "sg.state && sg.state.spec_seq > 0 && sg.state.arm_moving", 30_000, "the arm never moved on the first spec", run)
        first_actions = page.evaluate("sg.actions")
        page.close()
        closed = time.monotonic()
        wait_said(other, "sg.state && sg.state.spec_seq === 0 && !sg.state.arm_moving", 10_000, "the arm did not hold after the controlling page closed", run)
        print(f"controlling page closed mid-move: the servo dropped the spec and the arm stood still within {time.monotonic() - closed:.2f} s")
        page_state = other.evaluate("sg.state")
        if page_state["phase"] not in (None, "Acquire"):
            fail(f"after the page closed the servo is in {page_state['phase']}", run)

        # Second try, on a new page (it takes control): both outlines dragged by hand.
        # The scripted user's time and actions are this page's.
        opened = time.monotonic()
        page = open_controlling(browser, url, run)
        page.click("#box")
        drag_outline(page, 0, truth["left"], rng)
        drag_outline(page, 1, truth["right"], rng)
        wait_refined(page, run)
        pick_edge(page, run)
        residuals = page.evaluate("sg.residuals")
        print(f"outlined: residuals {['%.2f' % r for r in residuals]} px")
        page.screenshot(path=str(out / "03-outlined.png"))
        # `sentSpec`: what the page itself keeps of a published grasp (the message list
        # keeps only the newest 200).
        grasp_sent(page, run)
        wait_said(page, "sg.state && sg.state.spec_seq > 0", 15_000, "the servo never took the spec", run)
        wait_said(page, "sg.state && sg.state.phase === 'GraspPreparation'", 60_000, "the servo never reached GraspPreparation", run)
        page.screenshot(path=str(out / "04-servoing.png"))
        wait_said(
            page,
            "sg.state && (sg.state.outcome !== 'Running' || ['Grasp', 'Converged', 'Failed'].includes(sg.state.phase))",
            90_000,
            "the grasp never finished",
            run,
        )
        now = time.monotonic()
        finished = now - opened
        session = now - session_opened
        actions = page.evaluate("sg.actions")
        page.screenshot(path=str(out / "05-grasped.png"))
        browser.close()
    try:
        run.p.wait(60)
    except subprocess.TimeoutExpired:
        fail("the run did not end after the grasp", run)
    if not summary.exists():
        fail("no run summary", run)
    s = json.loads(summary.read_text())
    f = s.get("face") or {}
    print(
        f"the scripted user: {finished:.1f} s from opening the page to the servo closing the gripper, "
        f"{actions} user actions (paper: under a minute); the whole session, with the checks of bad "
        f"input, the jog and the interrupted first try: {session:.1f} s, {first_actions + actions} actions"
    )
    print(
        f"result: success={s['success']} servo={s['servo_outcome']} grasp point {f.get('grasp_point_error_mm')} mm, "
        f"approach {f.get('approach_error_deg')} deg, fingers {f.get('closing_error_deg')} deg; "
        f"spec midpoint {f.get('midpoint_error_mm')} mm off the true face ({f.get('normal_source')})"
    )
    if s["success"] is not True:
        fail(f"the grasp did not succeed on the truth: {s.get('failure')}", run)
    if s.get("gripper_closed") is not True:
        fail(f"the gripper did not close: {s.get('gripper_width_mm')} mm", run)
    if not (f["grasp_point_error_mm"] <= 5 and f["approach_error_deg"] <= 3 and f["closing_error_deg"] <= 5):
        fail(f"face grasp outside its bounds: {f}", run)
    # Edge 0 runs along the box's local x (config/scenes/box.toml: turned 25 deg): the
    # fingers were judged against, and so close along, its local y.
    import math
    y = (-math.sin(math.radians(25)), math.cos(math.radians(25)), 0.0)
    tc = f.get("true_closing") or [0, 0, 0]
    if abs(sum(a * b for a, b in zip(tc, y))) < 0.999:
        fail(f"the fingers were judged across {tc}, not across the edge picked", run)
    for l in run.lines:
        if "view encoding" in l or "views encoded" in l:
            print(l)
    print(f"ui browser test: passed; screenshots in {out}")


if __name__ == "__main__":
    main()
