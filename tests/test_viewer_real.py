"""The Rerun recording as a user sees it: rerun-sdk's own web viewer, in headless Chromium.

A small recording (the simulated arm drawing two letters of 30 steps, logged through the live
logger) is opened in rerun's web viewer (``rerun --serve-web`` on 127.0.0.1) in the system's
Chromium through Playwright, with software rendering (SwiftShader).  The viewer loads the .rrd
over plain HTTP (``?url=http://127.0.0.1:PORT/session.rrd``, a file server in the test): given
the file itself, ``rerun --serve-web FILE`` follows it for new data and keeps one core busy the
whole time (93-96 % measured, with no browser attached), which on a 2-core CI machine halves what
the software renderer gets.  The viewer plays the recording from its first step to its last
before the picture settles, so the recording's length is the wait: 2 x 30 steps, not 2 x 60.
One viewer launch serves every check: wait until the viewer has drawn, screenshot the default
blueprint and cut out each of its views, then assert that the 3-D view shows the arm, the table
and the observed and predicted paths (their colours inside its panel), that no view carries the
red error badge (e.g. "No transform path from tf#/world/... to the view's target frame"), and
that the plots and text logs are not empty.

Marked ``viewer``; skipped with the reason when Chromium or Playwright is missing.  Install:
``apt-get install chromium`` (or set CERNET_CHROMIUM to a Chromium binary) and
``pip install -e '.[test]'`` (Playwright); never ``playwright install``, the system browser is used.
The cut-out views are written to $CERNET_VIEWER_SHOTS when set (else the test's tmp folder).

    python -m pytest tests/test_viewer_real.py -q          # ~1-2 min, one viewer launch
    python tests/test_viewer_real.py FILE.rrd OUT.png      # a screenshot of any recording
"""

from __future__ import annotations

import io
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import quote

import numpy as np
import pytest

pytestmark = [pytest.mark.viewer, pytest.mark.timeout(900)]  # the viewer may take LOAD_TIMEOUT to draw

VIEWPORT = (1600, 1000)
CHROMIUM_ARGS = [
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
    "--no-sandbox",
    "--disable-dev-shm-usage",
]
LOAD_TIMEOUT = 600.0  # s; the viewer takes ~40 s to load under software rendering on an idle machine, 270 s in a CI run
SHOT_TIMEOUT_MS = 120_000  # one screenshot: software rendering on a loaded machine took over Playwright's default 30 s
BADGE = (236, 0, 79)  # the viewer's red error badge on a view's title bar
OBSERVED, PREDICTED, ARM = (40, 120, 255), (255, 140, 0), (200, 200, 210)  # as cernet_cli.viz.style logs them

# where the default blueprint puts each view, as fractions of the viewport (x0, y0, x1, y1):
# below the top bar, above the collapsed time panel; columns 3:2, left rows 3:2 (3-D above C and
# the Top-1 log, 3:2), right six equal rows.  Measured on 1600 x 1000 screenshots of rerun 0.41.
TOP, BOTTOM, SPLIT = 0.037, 0.970, 0.6


def _layout():
    h = BOTTOM - TOP
    mid = TOP + h * 3 / 5
    right = ["tip x", "tip y", "tip z", "prediction error", "class vector C over time", "session log"]
    views = {
        "3-D": (0.0, TOP, SPLIT, mid),
        "class vector C (now)": (0.0, mid, SPLIT * 3 / 5, BOTTOM),
        "Top-1 / Top-2 log": (SPLIT * 3 / 5, mid, SPLIT, BOTTOM),
    }
    for k, name in enumerate(right):
        views[name] = (SPLIT, TOP + h * k / 6, 1.0, TOP + h * (k + 1) / 6)
    return views


VIEWS = _layout()


def chromium_path() -> str | None:
    env = os.environ.get("CERNET_CHROMIUM")
    if env and Path(env).is_file():
        return env
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _image(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)


def colour_pixels(im: np.ndarray, rgb, tol: int = 18) -> int:
    """How many pixels of ``im`` are within ``tol`` of ``rgb`` on every channel."""
    return int((np.abs(im - np.asarray(rgb, dtype=np.int16)).max(axis=-1) <= tol).sum())


def screenshot_rrd(rrd, timeout: float = LOAD_TIMEOUT, viewport=VIEWPORT, settle: int = 3, log=None) -> np.ndarray:
    """Open ``rrd`` in rerun's web viewer served on 127.0.0.1 (the file over HTTP beside it) in
    headless Chromium, wait until the picture has stopped changing (``settle`` equal screenshots in a row, 3 s apart) and return
    the last screenshot as an (H, W, 3) array."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout
    from playwright.sync_api import sync_playwright

    rrd = Path(rrd).resolve()
    files = _serve_files(rrd.parent)  # the .rrd over HTTP: given the file, the rerun server follows it, a busy core
    web, grpc = _free_port(), _free_port()
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rerun",
            "--serve-web",
            "--bind",
            "127.0.0.1",
            "--web-viewer-port",
            str(web),
            "--port",
            str(grpc),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    t0 = time.monotonic()
    try:
        while True:
            if server.poll() is not None:
                raise RuntimeError(f"rerun --serve-web exited: {server.stderr.read().decode()[-2000:]}")
            try:
                socket.create_connection(("127.0.0.1", web), 0.5).close()
                break
            except OSError:
                if time.monotonic() - t0 > 60:
                    raise RuntimeError("rerun --serve-web did not open its port within 60 s") from None
                time.sleep(0.3)
        url = f"http://127.0.0.1:{web}/?url=" + quote(f"http://127.0.0.1:{files.server_address[1]}/{quote(rrd.name)}", safe="")
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium_path(), headless=True, args=CHROMIUM_ARGS)
            try:
                page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
                page.goto(url)
                prev, same, im = None, 0, None
                while time.monotonic() - t0 < timeout:
                    time.sleep(3)
                    try:
                        im = _image(page.screenshot(timeout=SHOT_TIMEOUT_MS))
                    except PlaywrightTimeout:  # the page is busy drawing: the next try, within the overall timeout
                        prev, same = None, 0
                        if log:
                            log(f"{time.monotonic() - t0:5.1f} s: a screenshot timed out")
                        continue
                    drawn = (im < 200).mean() > 0.02  # more than the white loading page
                    same = same + 1 if (prev is not None and drawn and np.abs(im - prev).mean() < 0.05) else 0
                    if log:
                        log(f"{time.monotonic() - t0:5.1f} s: drawn={drawn} settled={same}")
                    if same >= settle:
                        break
                    prev = im
                if im is None:
                    raise RuntimeError(f"no screenshot of the viewer within {timeout:.0f} s")
                return im
            finally:
                browser.close()
    finally:
        _stop(server)
        files.shutdown()
        files.server_close()


def _serve_files(folder: Path):
    """A threaded HTTP server of ``folder`` on 127.0.0.1 (any free port), with the CORS header the
    viewer's fetch from another port needs; ``.shutdown()`` ends it."""
    import functools
    import threading
    from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer

    class Handler(SimpleHTTPRequestHandler):
        def end_headers(self):
            self.send_header("Access-Control-Allow-Origin", "*")
            super().end_headers()

        def log_message(self, *args):  # quiet
            pass

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Handler, directory=str(folder)))
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return httpd


def _stop(proc):
    """End the server and the viewer binary that ``python -m rerun`` starts under it."""
    import signal

    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(10)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()


def crop(im: np.ndarray, box, inset: int = 8) -> np.ndarray:
    """The pixels of one view (``box`` from VIEWS), ``inset`` px in from its borders."""
    h, w = im.shape[:2]
    x0, y0, x1, y1 = box
    return im[int(y0 * h) + inset : int(y1 * h) - inset, int(x0 * w) + inset : int(x1 * w) - inset]


def _save_png(im: np.ndarray, path: Path) -> Path:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(im.astype(np.uint8)).save(path)
    return path


# --- a small recording: the simulated arm drawing two letters --------------------------------
def letter(kind: str, T: int) -> np.ndarray:
    """(T, 3) a small closed figure on the table (z = -0.40 m, in the Reachy arm's reach)."""
    s = np.linspace(0, 2 * np.pi, T)
    cx, cy, z = 0.30, 0.17, -0.40
    if kind == "a":
        x, y = cx + 0.045 * np.cos(s), cy + 0.045 * np.sin(s)
    else:
        x, y = cx + 0.05 * np.sin(s), cy + 0.04 * np.sin(2 * s)
    return np.stack([x, y, np.full(T, z) + 0.01 * np.sin(s / 2)], 1)


def record_session(path, T: int = 30, classes=("a", "b")):
    """Log what `cernet generate` logs, without a model: the command is the "prediction", the
    simulator's measured tip the observation; one-hot C; a disturbance window in the second letter.
    ``T`` steps a letter: the viewer plays them all before its picture settles (~1 s a step under load)."""
    from cernet_backends.reachy2021 import TIP_FRAME, URDF
    from cernet_backends.sim import SimBackend
    from cernet_cli.viz import Frame, VizConfig, open_viz

    classes = list(classes)
    be = SimBackend()
    be.connect()
    cfg = VizConfig(classes=classes, arm_urdf=URDF, tip_frame=TIP_FRAME, dt=0.05, title="cernet viewer test")
    viz = open_viz(f"save:{path}", config=cfg)
    try:
        be.home()
        for k, label in enumerate(classes):
            ref = letter(label, T)
            for _ in range(15):  # reach the start before the letter begins
                be.command(ref[0])
                be.tick()
            viz.begin(label, "closed loop", truth=ref)
            C = np.eye(len(classes))[k]
            for t in range(T):
                be.command(ref[t])
                be.tick()
                obs = be.observe()
                pred = ref[t] + [0.0, 0.0, 0.012]  # a prediction a little above the paper: two paths to see
                frame = Frame(
                    observed=obs,
                    predicted=pred,
                    future=ref[t : t + 10],
                    layer_errors=[abs(obs - pred).sum()],
                    class_vector=C,
                    disturbance=(k == 1 and 20 <= t < 26) or None,
                    joints=be.joint_positions(),
                )
                viz.step(t, frame)
    finally:
        viz.close()
        be.close()
    return Path(path)


# --- the checks: one viewer launch for all of them ---------------------------------------------
def _requirements():
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install -e '.[test]': the test extra has it)"
    if chromium_path() is None:
        return "no Chromium on this machine (apt-get install chromium, or set CERNET_CHROMIUM)"
    return None


@pytest.fixture(scope="module")
def viewer_shot(tmp_path_factory):
    why = _requirements()
    if why:
        pytest.skip(why)
    folder = tmp_path_factory.mktemp("viewer")
    rrd = record_session(folder / "session.rrd")
    im = screenshot_rrd(rrd)
    out = Path(os.environ.get("CERNET_VIEWER_SHOTS") or folder)
    _save_png(im, out / "viewer.png")
    for name, box in VIEWS.items():
        _save_png(crop(im, box, inset=0), out / f"view_{name.replace(' ', '_').replace('/', '')}.png")
    return im


def test_no_view_shows_the_error_badge(viewer_shot):
    badged = {name: colour_pixels(crop(viewer_shot, box, inset=0), BADGE, tol=12) for name, box in VIEWS.items()}
    assert all(n < 20 for n in badged.values()), f"error badges (red pixels per view): {badged}"


def test_the_3d_view_shows_the_arm_the_table_and_the_paths(viewer_shot):
    view = crop(viewer_shot, VIEWS["3-D"])
    seen = {
        "observed path": colour_pixels(view, OBSERVED, tol=30),
        "predicted path": colour_pixels(view, PREDICTED, tol=30),
        "arm": colour_pixels(view, ARM, tol=8),
    }
    assert all(n >= 40 for n in seen.values()), f"the 3-D view is missing something (pixels of each colour): {seen}"
    # the table: a large flat patch of one warm colour, not the white-grey background
    r, g, b = (view[..., i].astype(int) for i in range(3))
    table = int(((r - b > 20) & (g - b > 10) & (r > 150)).sum())
    assert table > 2000, f"no table under the letters ({table} table-coloured pixels)"


@pytest.mark.parametrize("name", ["tip x", "tip y", "tip z"])
def test_the_tip_plots_show_observed_and_predicted(viewer_shot, name):
    view = crop(viewer_shot, VIEWS[name])
    assert colour_pixels(view, OBSERVED, tol=30) > 40 and colour_pixels(view, PREDICTED, tol=30) > 40


@pytest.mark.parametrize("name", ["Top-1 / Top-2 log", "session log"])
def test_the_text_logs_have_rows(viewer_shot, name):
    view = crop(viewer_shot, VIEWS[name])
    body = view[66:]  # below the title bar and the table header
    dark = int((body.max(axis=-1) < 110).sum())  # text below the table header
    assert dark > 60, f"{name}: no rows below the header ({dark} dark pixels)"


if __name__ == "__main__":  # python tests/test_viewer_real.py FILE.rrd OUT.png
    rrd, png = sys.argv[1], Path(sys.argv[2])
    print(_save_png(screenshot_rrd(rrd, log=print), png))
