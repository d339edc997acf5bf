"""``deeppruner serve``: equal outputs to ``deeppruner predict``, limits, errors, queue, page."""

from __future__ import annotations

import io
import os
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

pytest.importorskip("starlette")
pytest.importorskip("python_multipart")
pytest.importorskip("httpx")

with warnings.catch_warnings():  # starlette 1.x prefers httpx2 but still works with httpx
    warnings.simplefilter("ignore")
    from starlette.testclient import TestClient  # noqa: E402

from deeppruner import cli  # noqa: E402
from deeppruner.inference import DEFAULT_PRECISION  # noqa: E402
from deeppruner.network.config import DEFAULT_MODEL  # noqa: E402
from deeppruner.inference.loading import load_predictor  # noqa: E402
from deeppruner.serve.app import (ASSETS_DIR, SCRATCH_PREFIX, ServeSettings, create_app,  # noqa: E402
                                  download_stem, scratch_dir)

H, W = 256, 320


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A 256x320 crop of the demo pair as L/000001.png and R/000001.png."""
    root = tmp_path_factory.mktemp("pair")
    paths = []
    for side in ("left", "right"):
        img = Image.open(ASSETS_DIR / f"demo_{side}.png").convert("RGB").crop((100, 30, 100 + W, 30 + H))
        (root / side[0].upper()).mkdir()
        path = root / side[0].upper() / "000001.png"
        img.save(path)
        paths.append(path)
    return paths[0], paths[1]


@pytest.fixture(scope="module")
def predictor():
    return load_predictor()  # the CLI's defaults: DEFAULT_MODEL, auto precision, cpu


@pytest.fixture(scope="module")
def client(predictor):
    with TestClient(create_app(predictor, ServeSettings())) as c:
        yield c


def _files(pair: tuple[Path, Path], left_name: str | None = None) -> dict:
    left, right = pair
    return {"left": (left_name or left.name, left.read_bytes(), "image/png"),
            "right": (right.name, right.read_bytes(), "image/png")}


def _png_bytes(h: int, w: int) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.zeros((h, w, 3), np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def _scratch_entries() -> set[str]:
    return {n for n in os.listdir(scratch_dir()) if n.startswith(SCRATCH_PREFIX)}


def test_outputs_equal_predict_cli(client, pair, tmp_path):
    """Every endpoint's file is byte-equal to what ``deeppruner predict`` writes, same name."""
    left, right = pair
    out = tmp_path / "out"
    assert cli.main(["predict", str(left), str(right), "-o", str(out), "--format", "png16,pfm,npy",
                     "--uncertainty", "--depth", "--focal", "300", "--baseline", "0.5", "--ply",
                     "--quiet"]) == 0
    before = _scratch_entries()
    cases = [("/v1/disparity?format=png16", "000001_disp.png"),
             ("/v1/disparity?format=pfm", "000001_disp.pfm"),
             ("/v1/disparity?format=npy", "000001_disp.npy"),
             ("/v1/uncertainty?format=pfm", "000001_unc.pfm"),
             ("/v1/depth?format=npy&focal=300&baseline=0.5", "000001_depth.npy"),
             ("/v1/pointcloud?focal=300&baseline=0.5", "000001.ply")]
    for url, name in cases:
        r = client.post(url, files=_files(pair))
        assert r.status_code == 200, r.text
        assert r.headers["content-disposition"] == f'attachment; filename="{name}"'
        assert r.content == (out / name).read_bytes(), url
    assert _scratch_entries() == before  # nothing left behind
    d = np.load(io.BytesIO(client.post("/v1/disparity?format=npy", files=_files(pair)).content))
    assert d.shape == (H, W) and d.dtype == np.float32


def test_bad_requests_get_json_errors_and_server_keeps_answering(client, predictor, pair):
    before = _scratch_entries()
    good = _files(pair)
    cases = [
        (dict(files={"left": good["left"]}), 400, "missing multipart field 'right'"),
        (dict(data={"x": "y"}), 400, "multipart/form-data"),
        (dict(files={"left": ("a.png", b"not an image at all", "image/png"), "right": good["right"]}),
         400, "left: not an image"),
        (dict(files={"left": good["left"], "right": ("r.png", _png_bytes(H, W + 16), "image/png")}),
         400, "a stereo pair must have one size"),
        (dict(files={"left": ("a.png", _png_bytes(8, 8), "image/png"),
                     "right": ("b.png", _png_bytes(8, 8), "image/png")}), 400, "at least 16 px"),
        (dict(files={"left": ("a.png", _png_bytes(H, W)[:200], "image/png"),
                     "right": ("b.png", _png_bytes(H, W)[:200], "image/png")}), 400, "not a readable image"),
    ]
    for kwargs, status, text in cases:
        r = client.post("/v1/disparity", **kwargs)
        assert r.status_code == status, r.text
        assert text in r.json()["error"] and r.json()["status"] == status
    for url, text in [("/v1/disparity?format=tiff", "format: unknown format 'tiff'"),
                      ("/v1/depth?focal=300", "focal and baseline"),
                      ("/v1/depth?focal=abc&baseline=1", "focal: not a number"),
                      ("/v1/pointcloud?focal=-1&baseline=1", "focal: must be a positive number")]:
        r = client.post(url, files=good)
        assert r.status_code == 400 and text in r.json()["error"], r.text
    assert client.get("/v1/nothing").status_code == 404
    assert client.get("/v1/disparity").status_code == 405
    assert client.get("/static/../app.py").status_code == 404

    # Size limits: pixels from the header (a 3000x3000 PNG of zeros is tiny on the wire), body size.
    with TestClient(create_app(predictor, ServeSettings(max_pixels=100_000, max_body_bytes=2 ** 20))) as small:
        big = _png_bytes(3000, 3000)
        r = small.post("/v1/disparity", files={"left": ("a.png", big), "right": ("b.png", big)})
        assert r.status_code == 413 and "over this server's limit of 100000" in r.json()["error"]
        r = small.post("/v1/disparity", files={"left": ("a.png", b"x" * (2 ** 20 + 10)), "right": ("b", b"")})
        assert r.status_code == 413 and "request body" in r.json()["error"]
        assert small.get("/healthz").status_code == 200
    # After all that, the server still answers and computes.
    assert client.get("/healthz").json()["status"] == "ok"
    r = client.post("/v1/disparity", files=_files(pair, "../../etc/pass wd.png"))
    assert r.status_code == 200
    assert r.headers["content-disposition"] == 'attachment; filename="pass_wd_disp.png"'
    assert _scratch_entries() == before


def test_download_stem_is_predicts_stem_and_safe():
    assert download_stem("000001.png") == "000001"
    assert download_stem("a.b.jpg") == "a.b"
    assert download_stem("C:\\x\\img 1.png") == "img_1"
    assert download_stem("../../..") == "left"
    assert download_stem(None) == "left"
    assert download_stem('x"; y.png') == "x___y"


class _BlockingPredictor:
    """Wraps a predictor; ``predict`` waits for ``release`` so requests pile up."""

    def __init__(self, inner) -> None:
        self.inner, self.config = inner, inner.config
        self.started, self.release = threading.Event(), threading.Event()

    def predict(self, left, right, seed=0):
        self.started.set()
        assert self.release.wait(30)
        return self.inner.predict(left, right, seed=seed)


def test_full_queue_gets_503_with_retry_after(predictor, pair):
    slow = _BlockingPredictor(predictor)
    with TestClient(create_app(slow, ServeSettings(max_queue=1))) as c:
        results: list[int] = []

        def post() -> None:
            results.append(c.post("/v1/disparity", files=_files(pair)).status_code)

        first = threading.Thread(target=post)
        first.start()
        assert slow.started.wait(30)
        second = threading.Thread(target=post)  # waits in the queue (max_queue=1)
        second.start()
        deadline = time.time() + 10
        while c.get("/healthz").json()["queue_length"] < 1 and time.time() < deadline:
            time.sleep(0.02)
        assert c.get("/healthz").json()["queue_length"] == 1
        r = c.post("/v1/disparity", files=_files(pair))
        assert r.status_code == 503 and int(r.headers["retry-after"]) >= 1
        assert "server busy" in r.json()["error"]
        slow.release.set()
        first.join(30)
        second.join(30)
        assert results == [200, 200]
        assert c.get("/healthz").json()["queue_length"] == 0


def test_page_demo_and_predict_json(client, pair):
    r = client.get("/")
    assert r.status_code == 200 and "Use the demo pair" in r.text
    for path in ("/static/app.js", "/static/viewer.js", "/static/style.css"):
        assert client.get(path).status_code == 200
    for side in ("left", "right"):
        assert client.get(f"/demo/{side}.png").content == (ASSETS_DIR / f"demo_{side}.png").read_bytes()
    health = client.get("/healthz").json()
    assert health["model"] == DEFAULT_MODEL and health["precision"] == DEFAULT_PRECISION and "queue_length" in health
    assert health["filter"] == "fusion+planes"  # --filter auto --planes auto on the default model
    body = client.post("/v1/predict?focal=300&baseline=0.5", files=_files(pair)).json()
    assert body["width"] == W and body["height"] == H
    assert body["images"]["disparity"].startswith("data:image/png;base64,")
    assert {d["name"] for d in body["downloads"]} >= {"000001_disp.png", "000001_unc.png", "000001.ply"}
    assert 0 < body["points"]["count"] <= body["points"]["total"]
    assert body["calibration"]["assumed"] is False
    assert set(body["timings"]) == {"queue_s", "decode_s", "inference_s", "encode_s", "total_s"}


@pytest.mark.parametrize("argv, message", [
    (["--max-queue", "-1"], "--max-queue: must be >= 0"),
    (["--max-pixels", "0"], "--max-pixels: must be positive"),
    (["--port", "0"], "--port: must be 1..65535"),
    (["--max-body-mb", "0"], "--max-body-mb: must be positive"),
])
def test_serve_option_errors(argv, message, capsys):
    assert cli.main(["serve", *argv]) == 2
    assert message in capsys.readouterr().err


def test_a_vertically_misaligned_pair_is_noted(predictor, pair, tmp_path):
    """The right view moved down by 1.5 rows: the answer says it was corrected, the aligned pair says nothing."""
    from deeppruner.inference.alignment import resample_rows

    right = np.asarray(Image.open(pair[1]).convert("RGB"))
    moved = tmp_path / "moved.png"
    Image.fromarray(resample_rows(right, np.full(right.shape[:2], -1.5, np.float32))).save(moved)
    with TestClient(create_app(predictor, ServeSettings())) as c:
        files = {"left": ("l.png", pair[0].read_bytes(), "image/png"),
                 "right": ("r.png", moved.read_bytes(), "image/png")}
        r = c.post("/v1/disparity", files=files)
        assert r.status_code == 200 and "vertically misaligned" in r.headers["X-Notes"]
        j = c.post("/v1/predict", files=files).json()
        assert len(j["notes"]) == 1 and "predicted again" in j["notes"][0]
        plain = c.post("/v1/predict", files=_files(pair)).json()
        assert plain["notes"] == []


def test_a_pair_reaching_beyond_the_networks_is_shrunk_with_a_note(predictor, tmp_path):
    """Random texture seen 200 px apart: ``--scale auto`` (the default) predicts it at 3/4 and says so."""
    rng = np.random.default_rng(3)
    coarse = rng.integers(0, 256, (128, 485, 3), dtype=np.uint8)
    scene = np.repeat(np.repeat(coarse, 2, axis=0), 2, axis=1)  # 256 x 970
    files = {}
    for side, view in (("left", scene[:, :768]), ("right", scene[:, 200:968])):
        buf = io.BytesIO()
        Image.fromarray(np.ascontiguousarray(view)).save(buf, format="PNG")
        files[side] = (f"{side}.png", buf.getvalue(), "image/png")
    with TestClient(create_app(predictor, ServeSettings())) as c:
        r = c.post("/v1/disparity", files=files)
    assert r.status_code == 200, r.text
    assert "disparities reach about 200 px" in r.headers["X-Notes"] and "--scale 0.75" in r.headers["X-Notes"]
