"""Reading a request: multipart uploads, image headers and decoding, query parameters.

Everything here works on bytes in memory (no client data ever names a server path) and
reports a bad request as a :class:`ServeError` with its HTTP status.
"""

from __future__ import annotations

import io
import math
import re
from typing import Any

import numpy as np

from ..errors import DeepPrunerInputError
from ..inference.outputs import DISPARITY_FORMATS, Calibration
from ..io import _to_rgb8


class ServeError(Exception):
    """An HTTP error with a one-line message (sent as JSON)."""

    def __init__(self, status: int, message: str, headers: dict[str, str] | None = None) -> None:
        super().__init__(message)
        self.status = status
        self.message = message
        self.headers = headers or {}


def parse_multipart(body: bytes, content_type: str,
                    max_parts: int = 8) -> dict[str, tuple[str | None, bytes]]:
    """``{field name: (file name or None, bytes)}`` of a ``multipart/form-data`` body, in memory."""
    from python_multipart import MultipartParser
    from python_multipart.multipart import parse_options_header

    mime, params = parse_options_header(content_type or "")
    if mime != b"multipart/form-data" or not params.get(b"boundary"):
        raise ServeError(400, "expected a multipart/form-data body with image fields 'left' and 'right'")
    parts: dict[str, tuple[str | None, bytes]] = {}
    state: dict[str, Any] = {"headers": {}, "field": b"", "value": b"", "data": []}

    def on_part_begin() -> None:
        state.update(headers={}, field=b"", value=b"", data=[])

    def on_header_field(data: bytes, start: int, end: int) -> None:
        state["field"] += data[start:end]

    def on_header_value(data: bytes, start: int, end: int) -> None:
        state["value"] += data[start:end]

    def on_header_end() -> None:
        state["headers"][state["field"].strip().lower()] = state["value"].strip()
        state["field"], state["value"] = b"", b""

    def on_part_data(data: bytes, start: int, end: int) -> None:
        state["data"].append(data[start:end])

    def on_part_end() -> None:
        _, disp = parse_options_header(state["headers"].get(b"content-disposition", b""))
        name = disp.get(b"name")
        if name is None:
            raise ServeError(400, "multipart part without a field name")
        if len(parts) >= max_parts:
            raise ServeError(400, f"too many multipart fields (at most {max_parts})")
        filename = disp.get(b"filename")
        parts[name.decode("utf-8", "replace")] = (
            None if filename is None else filename.decode("utf-8", "replace"), b"".join(state["data"]))

    callbacks = {"on_part_begin": on_part_begin, "on_header_field": on_header_field,
                 "on_header_value": on_header_value, "on_header_end": on_header_end,
                 "on_part_data": on_part_data, "on_part_end": on_part_end}
    parser = MultipartParser(params[b"boundary"], callbacks)  # type: ignore[arg-type]
    try:
        parser.write(body)
        parser.finalize()
    except ServeError:
        raise
    except Exception as exc:  # noqa: BLE001 - any parser failure is the client's malformed body
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ServeError(400, f"malformed multipart body ({reason})") from None
    return parts


def download_stem(filename: str | None) -> str:
    """The output stem ``predict`` would use for this upload name, made safe for a header."""
    name = re.split(r"[\\/]", filename or "")[-1]
    stem = name.rsplit(".", 1)[0] if "." in name.lstrip(".") else name
    stem = re.sub(r"[^A-Za-z0-9._-]", "_", stem)[:100].strip(".")
    return stem or "left"


def _open_image(field: str, data: bytes, max_pixels: int) -> Any:
    """A lazily opened Pillow image (header only) within the pixel limit."""
    from PIL import Image

    if not data:
        raise ServeError(400, f"{field}: empty file")
    try:
        img = Image.open(io.BytesIO(data))
    except Image.DecompressionBombError:
        raise ServeError(413, f"{field}: image is too large to open") from None
    except Exception:  # noqa: BLE001 - Pillow raises several types for non-images
        raise ServeError(400, f"{field}: not an image (cannot identify the image format)") from None
    w, h = img.size
    if w * h > max_pixels:
        raise ServeError(413, f"{field}: image is {w}x{h} = {w * h} pixels, over this server's "
                              f"limit of {max_pixels}")
    return img


def _decode(field: str, img: Any) -> np.ndarray:
    """HxWx3 uint8 RGB exactly as :func:`deeppruner.io.read_image` gives it."""
    try:
        img.load()
    except Exception as exc:  # noqa: BLE001 - truncated/corrupt data
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ServeError(400, f"{field}: not a readable image ({reason})") from None
    if img.width == 0 or img.height == 0:
        raise ServeError(400, f"{field}: image has zero size")
    try:
        return _to_rgb8(img, field)
    except DeepPrunerInputError as exc:
        raise ServeError(400, str(exc)) from None


def _query_float(query: Any, name: str) -> float | None:
    text = query.get(name)
    if text is None or text == "":
        return None
    try:
        value = float(text)
    except ValueError:
        raise ServeError(400, f"{name}: not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ServeError(400, f"{name}: must be a positive number, got {text!r}")
    return value


def _query_format(query: Any) -> str:
    fmt = (query.get("format") or "png16").strip().lower()
    if fmt not in DISPARITY_FORMATS:
        raise ServeError(400, f"format: unknown format {fmt!r}; choose from {', '.join(DISPARITY_FORMATS)}")
    return fmt


def _query_calibration(query: Any, required: bool) -> Calibration | None:
    focal, baseline = _query_float(query, "focal"), _query_float(query, "baseline")
    if focal is None or baseline is None:
        if required or focal is not None or baseline is not None:
            raise ServeError(400, "focal and baseline query parameters are both required (pixels, metres)")
        return None
    return Calibration(focal=focal, baseline=baseline)


