"""The ``deeppruner serve`` ASGI application (Starlette): disparity over HTTP and a web page.

Endpoints
---------
``GET /healthz``
    JSON: model, precision, device, queue length, limits.
``POST /v1/disparity?format=png16|pfm|npy``, ``/v1/uncertainty?format=...``,
``/v1/depth?format=...&focal=F&baseline=B``, ``/v1/pointcloud?focal=F&baseline=B[&ascii=1]``
    Multipart fields ``left`` and ``right`` (image files).  The answer is the file
    ``deeppruner predict`` writes for the same pair, byte for byte, under the same name
    (``Content-Disposition: attachment; filename="<left stem>_disp.png"`` and so on); an
    ``X-Notes`` header carries what ``predict`` would print as notes (a corrected vertical
    misalignment, ``--vertical-align``), joined by `` | ``.
``POST /v1/predict[?focal=F&baseline=B]``
    What the web page uses: JSON with the colour maps, every output file (base64), a
    subsampled point cloud, timings and ``notes`` (a list, as ``X-Notes``).  Without ``focal``/``baseline`` the point cloud uses
    focal = image width and baseline = 1 (marked ``"assumed": true``).
``GET /``, ``GET /static/...``, ``GET /demo/left.png``, ``GET /demo/right.png``
    The page, its script and the package's demo pair.

Decisions
---------
* **Same code paths as predict.**  Images are decoded with the reader ``predict`` uses
  (:func:`deeppruner.io._to_rgb8` on a Pillow image opened from memory), predicted by the
  same :class:`~deeppruner.inference.Predictor` with the same seed, and written by
  :func:`deeppruner.inference.save_prediction`.  The writers are path based (atomic
  renames), so outputs are written into a private temporary folder (``/dev/shm`` when it
  exists, else the system temp folder), read back and the folder removed before the answer
  is sent; nothing stays on disk, even when a request fails.  Uploaded file names are used
  only for the ``Content-Disposition`` name (reduced to ``[A-Za-z0-9._-]``); no part of a
  request ever names a path on the server.
* **Limits, cheapest first.**  Body size from ``Content-Length`` and while streaming (413),
  then the multipart fields (400), the query (400), image sizes from the headers before any
  pixel is decoded (413 over ``max_pixels``; 400 for a mismatched pair or a side under
  16 px), the memory estimate (413), then the queue (503 with ``Retry-After``).
* **One inference at a time** on one worker thread (:mod:`deeppruner.serve.queue`).
* Every error is ``{"error": "<one line>", "status": <code>}``.
"""

from __future__ import annotations

import base64
import math
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import DeepPrunerInputError
from ..inference.notes import prediction_notes
from ..inference.scaling import colour_settings
from ..inference.memory import check_predictor_memory
from ..inference.outputs import Calibration, depth_to_points, disparity_to_depth
from ..inference.pairs import check_pair_sizes
from ..inference.precision import DEFAULT_PRECISION
from ..inference.predictor import DEFAULT_FILTER, Predictor
from ..inference.running import PairResult, SaveOptions, save_prediction
from ..network.config import DEFAULT_MODEL
from .queue import InferenceQueue, QueueFull
from .requests import (
    ServeError,
    _decode,
    _open_image,
    _query_calibration,
    _query_format,
    download_stem,
    parse_multipart,
)

__all__ = ["ServeError", "ServeSettings", "create_app", "scratch_dir", "parse_multipart"]

PACKAGE_DIR = Path(__file__).resolve().parents[1]
ASSETS_DIR = PACKAGE_DIR / "assets"
STATIC_DIR = Path(__file__).resolve().parent / "static"
DEMO_FILES = {"left.png": ASSETS_DIR / "demo_left.png", "right.png": ASSETS_DIR / "demo_right.png"}
SCRATCH_PREFIX = "deeppruner-serve-"
VIEWER_MAX_POINTS = 60_000
_MEDIA = {".png": "image/png", ".pfm": "application/octet-stream",
          ".npy": "application/octet-stream", ".ply": "application/octet-stream"}
_SUFFIX = {"png16": ".png", "pfm": ".pfm", "npy": ".npy"}


@dataclass(frozen=True)
class ServeSettings:
    """Server limits and what ``/healthz`` reports."""

    model_name: str = DEFAULT_MODEL
    precision: str = DEFAULT_PRECISION  # what --precision auto means on this CPU
    filter: str = DEFAULT_FILTER  # --filter: what the predictor applies after the network
    device: str = "cpu"
    max_queue: int = 4
    max_pixels: int = 2_000_000
    max_body_bytes: int = 32 * 2 ** 20
    seed: int = 0


def scratch_dir() -> str:
    """Folder the per-request output folders are made in (``/dev/shm`` if writable)."""
    shm = "/dev/shm"
    if os.path.isdir(shm) and os.access(shm, os.W_OK):
        return shm
    return tempfile.gettempdir()


# --------------------------------------------------------------------------- request parsing


# --------------------------------------------------------------------------- the work

@dataclass
class Computed:
    """One request's outputs: files by download name, the raw result, timings (s) and notes
    (what ``predict`` prints as ``note:`` lines, e.g. a corrected vertical misalignment)."""

    files: dict[str, bytes]
    result: PairResult
    timings: dict[str, float]
    points: dict[str, Any] | None = None
    notes: list[str] = field(default_factory=list)


def _viewer_points(result: PairResult, calib: Calibration) -> dict[str, Any]:
    """A subsampled coloured point cloud for the page (base64 float32 xyz, uint8 rgb)."""
    depth = disparity_to_depth(result.disparity, calib.focal, calib.baseline, calib.doffs)
    points, index = depth_to_points(depth, calib.focal, calib.cx, calib.cy)
    total = len(points)
    if total:
        far = np.percentile(points[:, 2], 98)  # a few near-zero disparities are very far away
        keep = np.flatnonzero(points[:, 2] <= far)
        keep = keep[:: max(1, math.ceil(len(keep) / VIEWER_MAX_POINTS))]
        points, index = points[keep], index[keep]
    colors = result.left_rgb.reshape(-1, 3)[index]
    return {"count": int(len(points)), "total": int(total),
            "xyz": base64.b64encode(np.ascontiguousarray(points, dtype="<f4").tobytes()).decode(),
            "rgb": base64.b64encode(np.ascontiguousarray(colors, dtype=np.uint8).tobytes()).decode()}


class Service:
    """The model, the queue and the request pipeline shared by every endpoint."""

    def __init__(self, predictor: Predictor, settings: ServeSettings) -> None:
        self.predictor = predictor
        self.settings = settings
        self.queue = InferenceQueue(settings.max_queue)
        self.colours = colour_settings(predictor)  # SaveOptions' max_disp and stretch_color
        self.served = 0
        self._mean_seconds = 1.0

    def retry_after(self) -> str:
        """Seconds until a place in the queue is likely free (at least 1)."""
        return str(max(1, math.ceil(self._mean_seconds * (self.queue.waiting + 1))))

    def health(self) -> dict[str, Any]:
        """What ``GET /healthz`` answers."""
        s = self.settings
        # the filter the predictor applies (what --filter auto resolved to), else the settings' name
        filter_name = getattr(self.predictor, "filter_name", None) or s.filter
        return {"status": "ok", "model": s.model_name, "precision": s.precision, "filter": filter_name,
                "device": s.device, "queue_length": self.queue.waiting, "busy": self.queue.running,
                "max_queue": s.max_queue, "max_pixels": s.max_pixels,
                "max_body_bytes": s.max_body_bytes, "served": self.served}

    async def handle(self, request: Any, make_options: Callable[[Any], SaveOptions],
                     viewer_calib: Callable[[Any, tuple[int, int]], Calibration] | None = None
                     ) -> Computed:
        """Read, check, queue and compute one request; raises :class:`ServeError`."""
        start = time.perf_counter()
        body = await self._read_body(request)
        fields = parse_multipart(body, request.headers.get("content-type", ""))
        for name in ("left", "right"):
            if name not in fields:
                raise ServeError(400, f"missing multipart field {name!r} (an image file)")
        options = make_options(request.query_params)
        left_img = _open_image("left", fields["left"][1], self.settings.max_pixels)
        right_img = _open_image("right", fields["right"][1], self.settings.max_pixels)
        ls, rs = (left_img.height, left_img.width), (right_img.height, right_img.width)
        try:
            check_pair_sizes("left", "right", ls, rs)
        except DeepPrunerInputError as exc:
            raise ServeError(400, str(exc)) from None
        try:
            check_predictor_memory("left", self.predictor, ls[0], ls[1], self.settings.device)
        except DeepPrunerInputError as exc:
            raise ServeError(413, str(exc)) from None
        calib = viewer_calib(request.query_params, ls) if viewer_calib is not None else None
        stem = download_stem(fields["left"][0])
        queued = time.perf_counter()

        def work() -> Computed:
            began = time.perf_counter()
            left_rgb, right_rgb = _decode("left", left_img), _decode("right", right_img)
            decoded = time.perf_counter()
            with prediction_notes() as notes:
                disparity, uncertainty = self.predictor.predict(left_rgb, right_rgb, seed=self.settings.seed)
            predicted = time.perf_counter()
            result = PairResult(Path("left"), Path("right"), left_rgb, disparity, uncertainty,
                                predicted - decoded)
            files: dict[str, bytes] = {}
            with tempfile.TemporaryDirectory(prefix=SCRATCH_PREFIX, dir=scratch_dir()) as tmp:
                for path in save_prediction(Path(tmp) / "pair", result, options):
                    files[stem + path.name[len("pair"):]] = path.read_bytes()
            points = _viewer_points(result, calib) if calib is not None else None
            done = time.perf_counter()
            self._mean_seconds = 0.8 * self._mean_seconds + 0.2 * (done - began)
            self.served += 1
            return Computed(files, result, {"queue_s": began - queued, "decode_s": decoded - began,
                                            "inference_s": predicted - decoded,
                                            "encode_s": done - predicted}, points, [str(n) for n in notes])

        try:
            computed = await self.queue.run(work)
        except QueueFull:
            raise ServeError(503, f"server busy: {self.settings.max_queue} request(s) already waiting; "
                                  "retry later", {"Retry-After": self.retry_after()}) from None
        computed.timings["total_s"] = time.perf_counter() - start
        return computed

    async def _read_body(self, request: Any) -> bytes:
        limit = self.settings.max_body_bytes
        length = request.headers.get("content-length")
        if length is not None:
            try:
                declared = int(length)
            except ValueError:
                raise ServeError(400, f"bad Content-Length header {length!r}") from None
            if declared > limit:
                raise ServeError(413, f"request body of {declared} bytes is over this server's limit "
                                      f"of {limit} bytes")
        chunks, size = [], 0
        async for chunk in request.stream():
            size += len(chunk)
            if size > limit:
                raise ServeError(413, f"request body is over this server's limit of {limit} bytes")
            chunks.append(chunk)
        return b"".join(chunks)


# --------------------------------------------------------------------------- the app

def create_app(predictor: Predictor, settings: ServeSettings | None = None) -> Any:
    """The Starlette application serving ``predictor`` (loaded once by the caller)."""
    from starlette.applications import Starlette
    from starlette.exceptions import HTTPException
    from starlette.requests import Request
    from starlette.responses import FileResponse, JSONResponse, Response
    from starlette.routing import Mount, Route
    from starlette.staticfiles import StaticFiles

    service = Service(predictor, settings or ServeSettings())

    def error(status: int, message: str, headers: dict[str, str] | None = None) -> JSONResponse:
        return JSONResponse({"error": message, "status": status}, status_code=status, headers=headers)

    def file_endpoint(make_options: Callable[[Any], SaveOptions], pick: Callable[[Any], str]):
        async def endpoint(request: Request) -> Response:
            computed = await service.handle(request, make_options)
            suffix = pick(request.query_params)
            name = next(n for n in computed.files if n.endswith(suffix))
            headers = {"Content-Disposition": f'attachment; filename="{name}"',
                       "X-Inference-Seconds": f"{computed.timings['inference_s']:.4f}"}
            if computed.notes:
                headers["X-Notes"] = " | ".join(computed.notes)
            return Response(computed.files[name], media_type=_MEDIA[Path(name).suffix], headers=headers)
        return endpoint

    def base(query: Any, **kw: Any) -> SaveOptions:
        return SaveOptions(formats=(_query_format(query),), **service.colours, **kw)

    disparity = file_endpoint(lambda q: base(q), lambda q: "_disp" + _SUFFIX[_query_format(q)])
    uncertainty = file_endpoint(lambda q: base(q, uncertainty=True),
                                lambda q: "_unc" + _SUFFIX[_query_format(q)])
    depth = file_endpoint(lambda q: base(q, calibration=_query_calibration(q, True)),
                          lambda q: "_depth" + _SUFFIX[_query_format(q)])

    def ply_options(q: Any) -> SaveOptions:
        ascii_flag = (q.get("ascii") or "0").lower()
        if ascii_flag not in ("0", "1", "true", "false"):
            raise ServeError(400, f"ascii: expected 0 or 1, got {ascii_flag!r}")
        return SaveOptions(formats=("png16",), calibration=_query_calibration(q, True), ply=True,
                           ply_binary=ascii_flag in ("0", "false"), **service.colours)

    pointcloud = file_endpoint(ply_options, lambda q: ".ply")

    def page_calibration(q: Any, size: tuple[int, int]) -> Calibration:
        return _query_calibration(q, False) or Calibration(focal=float(size[1]), baseline=1.0)

    async def predict_json(request: Request) -> Response:
        def options(q: Any) -> SaveOptions:
            calib = _query_calibration(q, False)
            return SaveOptions(formats=("png16",), color=True, uncertainty=True, calibration=calib,
                               ply=calib is not None, **service.colours)

        computed = await service.handle(request, options, page_calibration)
        files = computed.files
        q = request.query_params
        calib = page_calibration(q, computed.result.disparity.shape)
        d = computed.result.disparity
        u = computed.result.uncertainty

        def data_url(suffix: str) -> str:
            name = next(n for n in files if n.endswith(suffix))
            return "data:image/png;base64," + base64.b64encode(files[name]).decode()

        return JSONResponse({
            "model": service.settings.model_name, "precision": service.settings.precision,
            "width": int(d.shape[1]), "height": int(d.shape[0]),
            "timings": {k: round(v, 4) for k, v in computed.timings.items()},
            "calibration": {"focal": calib.focal, "baseline": calib.baseline,
                            "assumed": _query_calibration(q, False) is None},
            "stats": {"disparity_min": float(np.nanmin(d)), "disparity_max": float(np.nanmax(d)),
                      "disparity_mean": float(np.nanmean(d)), "uncertainty_mean": float(np.nanmean(u))},
            "images": {"disparity": data_url("_disp_color.png"), "uncertainty": data_url("_unc_color.png")},
            "downloads": [{"name": n, "data": base64.b64encode(b).decode()} for n, b in files.items()],
            "points": computed.points,
            "notes": computed.notes,
        })

    async def healthz(request: Request) -> Response:
        return JSONResponse(service.health())

    async def index(request: Request) -> Response:
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html")

    def demo(name: str):
        async def endpoint(request: Request) -> Response:
            return FileResponse(DEMO_FILES[name], media_type="image/png",
                                headers={"Content-Disposition": f'inline; filename="demo_{name}"'})
        return endpoint

    async def on_serve_error(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, ServeError)
        return error(exc.status, exc.message, exc.headers)

    async def on_http_error(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, HTTPException)
        return error(exc.status_code, str(exc.detail), dict(exc.headers or {}))

    async def on_input_error(request: Request, exc: Exception) -> Response:
        return error(400, str(exc).splitlines()[0])

    async def on_crash(request: Request, exc: Exception) -> Response:
        reason = str(exc).splitlines()[0] if str(exc) else ""
        return error(500, f"internal error: {type(exc).__name__}{': ' + reason if reason else ''}")

    routes = [
        Route("/", index, methods=["GET"]),
        Route("/healthz", healthz, methods=["GET"]),
        Route("/demo/left.png", demo("left.png"), methods=["GET"]),
        Route("/demo/right.png", demo("right.png"), methods=["GET"]),
        Route("/v1/disparity", disparity, methods=["POST"]),
        Route("/v1/uncertainty", uncertainty, methods=["POST"]),
        Route("/v1/depth", depth, methods=["POST"]),
        Route("/v1/pointcloud", pointcloud, methods=["POST"]),
        Route("/v1/predict", predict_json, methods=["POST"]),
        Mount("/static", StaticFiles(directory=STATIC_DIR), name="static"),
    ]
    app = Starlette(routes=routes, exception_handlers={
        ServeError: on_serve_error, HTTPException: on_http_error,
        DeepPrunerInputError: on_input_error, Exception: on_crash})
    app.state.service = service
    return app
