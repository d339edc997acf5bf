"""The ``deeppruner serve`` web page in a real browser (Debian's chromium through Playwright).

Starts ``python -m deeppruner serve`` on a free 127.0.0.1 port, loads the page, clicks "Use the
demo pair" and checks the images and the point-cloud canvas, then uploads a pair whose
disparities reach 200 px through the form and checks that the page shows the server's note.  Skipped only when chromium is
absent and ``CI`` is not set; in CI it must run (``.ci/run`` installs chromium).
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import pytest

CHROMIUM = os.environ.get("DEEPPRUNER_CHROMIUM", "/usr/bin/chromium")
IN_CI = os.environ.get("CI", "").lower() not in ("", "0", "false", "no")
ARTIFACTS = Path(__file__).resolve().parent / "artifacts"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]

if not Path(CHROMIUM).exists() and not IN_CI:
    pytest.skip(f"{CHROMIUM} not installed (apt-get install chromium chromium-driver)", allow_module_level=True)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server():
    """``deeppruner serve`` in a subprocess; yields its base URL."""
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "deeppruner", "serve", "--host", "127.0.0.1",
                             "--port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.time() + 120
        while True:
            if proc.poll() is not None:
                pytest.fail(f"deeppruner serve exited: {proc.stdout.read().decode(errors='replace')}")
            try:
                with urllib.request.urlopen(url + "/healthz", timeout=2) as r:
                    if json.load(r)["status"] == "ok":
                        break
            except OSError:
                pass
            if time.time() > deadline:
                pytest.fail("deeppruner serve did not answer /healthz within 120 s")
            time.sleep(0.3)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


def _far_pair(folder: Path) -> tuple[Path, Path]:
    """Random 2x2-cell texture seen 200 px apart at 256x768, as left.png and right.png."""
    import numpy as np
    from PIL import Image

    rng = np.random.default_rng(5)
    scene = np.repeat(np.repeat(rng.integers(0, 256, (128, 485, 3), dtype=np.uint8), 2, axis=0), 2, axis=1)
    paths = (folder / "far_left.png", folder / "far_right.png")
    for path, view in zip(paths, (scene[:, :768], scene[:, 200:968])):
        Image.fromarray(np.ascontiguousarray(view)).save(path)
    return paths


def test_page_demo_pair_in_chromium(server, tmp_path):
    assert Path(CHROMIUM).exists(), f"{CHROMIUM} missing: CI must install chromium (see .ci/run)"
    sync_api = pytest.importorskip("playwright.sync_api") if not IN_CI else __import__(
        "playwright.sync_api", fromlist=["sync_playwright"])
    profile = tempfile.mkdtemp(prefix="deeppruner-chromium-")
    try:
        with sync_api.sync_playwright() as pw:
            # A persistent context on a fresh folder is Playwright's way to pass --user-data-dir.
            browser = pw.chromium.launch_persistent_context(
                profile, executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS,
                viewport={"width": 1280, "height": 1100})
            try:
                page = browser.new_page()
                errors: list[str] = []
                page.on("pageerror", lambda e: errors.append(str(e)))
                page.goto(server + "/")
                page.click("#demo")
                page.wait_for_function("document.body.dataset.state === 'done' || "
                                       "document.body.dataset.state === 'error'", timeout=90_000)
                assert page.evaluate("document.body.dataset.state") == "done", page.inner_text("#status")
                for img in ("left-view", "disparity", "uncertainty"):
                    page.wait_for_function(f"document.getElementById('{img}').complete", timeout=10_000)
                    assert page.evaluate(f"document.getElementById('{img}').naturalWidth") == 640, img
                drawn = page.evaluate("""() => {
                    const c = document.getElementById('cloud');
                    const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
                    let n = 0;
                    for (let i = 0; i < d.length; i += 4) if (d[i] + d[i + 1] + d[i + 2] > 3 * 40) n++;
                    return n;
                }""")
                assert drawn > 2000, f"point cloud canvas has only {drawn} drawn pixels"
                assert page.locator("#downloads a").count() >= 4
                assert "inference" in page.inner_text("#timings")
                assert page.locator("#notes").is_hidden()  # the demo pair needs no correction
                shot = tmp_path / "serve_page.png"
                page.screenshot(path=str(shot), full_page=True)
                ARTIFACTS.mkdir(exist_ok=True)
                shutil.copy(shot, ARTIFACTS / "serve_page.png")
                # A pair seen 200 px apart, uploaded through the form: the page shows the server's note.
                left, right = _far_pair(tmp_path)
                page.set_input_files("#left", str(left))
                page.set_input_files("#right", str(right))
                page.click("#run")
                page.wait_for_function("document.body.dataset.state === 'done' || "
                                       "document.body.dataset.state === 'error'", timeout=90_000)
                assert page.evaluate("document.body.dataset.state") == "done", page.inner_text("#status")
                assert page.locator("#notes").is_visible()
                assert "Note: disparities reach about 200 px" in page.inner_text("#notes")
                page.wait_for_function("document.getElementById('disparity').complete && "
                                       "document.getElementById('disparity').naturalWidth > 0", timeout=10_000)
                assert page.evaluate("document.getElementById('disparity').naturalWidth") == 768  # input size
                page.screenshot(path=str(tmp_path / "serve_page_note.png"), full_page=True)
                shutil.copy(tmp_path / "serve_page_note.png", ARTIFACTS / "serve_page_note.png")
            finally:
                browser.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)
