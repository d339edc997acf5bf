"""Stereo video in, colour-mapped disparity video out.

Video goes through **imageio** with its **imageio-ffmpeg** backend: imageio is a long-kept,
widely used reader/writer with a small pure-Python API, and the imageio-ffmpeg wheel bundles
a static ffmpeg binary, so it works offline with no system ffmpeg and no compiler (PyAV or
OpenCV would pull in much larger binary stacks).  Both are an optional extra
(``pip install 'deeppruner[video]'``), imported only when a video is processed.

Input is either two videos (left and right view, read in lockstep) or one side-by-side video
whose left half is the left view.  The output is an H.264 MP4 (yuv420p, the format every
player reads) at the input's frame rate; frames of odd size are padded by one black row or
column because yuv420p needs even sizes.  The output file is written atomically.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from ..errors import DeepPrunerInputError
from ..io import PathLike, atomic_write
from . import outputs

__all__ = ["VideoSummary", "frame_pairs", "predict_video"]


def _imageio() -> Any:
    try:
        import imageio.v2 as iio
        import imageio_ffmpeg  # noqa: F401 - the FFMPEG plugin needs it; fail early and clearly
    except ImportError:
        raise DeepPrunerInputError(
            "--video: needs the optional packages imageio and imageio-ffmpeg "
            "(pip install 'deeppruner[video]')") from None
    return iio


def _open_reader(iio: Any, path: PathLike) -> Any:
    p = Path(path)
    if not p.is_file():
        raise DeepPrunerInputError(f"{path}: video file not found")
    try:
        return iio.get_reader(str(p), format="FFMPEG")
    except Exception as exc:  # noqa: BLE001 - ffmpeg reports any unreadable file as OSError/RuntimeError
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DeepPrunerInputError(f"{path}: not a readable video ({first})") from None


def _frame_count(reader: Any, path: PathLike) -> int:
    """Exact number of frames (ffmpeg decodes the stream to count; headers can be wrong)."""
    try:
        return int(reader.count_frames())
    except Exception as exc:  # noqa: BLE001 - ffmpeg reports any failure as OSError/RuntimeError
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DeepPrunerInputError(f"{path}: cannot count the video's frames ({first})") from None


def frame_pairs(left: PathLike, right: PathLike | None = None,
                side_by_side: bool = False) -> tuple[float, Iterator[tuple[np.ndarray, np.ndarray]]]:
    """(frames per second, iterator of (left, right) HxWx3 uint8 frames).

    With ``side_by_side`` only ``left`` is read and each frame is split in two halves
    (an odd width drops the middle column).  Two videos must have the same number of
    frames (counted before the first frame is read).
    """
    iio = _imageio()
    if side_by_side == (right is not None):
        raise DeepPrunerInputError(
            "--video: give LEFT.mp4 RIGHT.mp4, or one SBS.mp4 with --side-by-side")
    readers = [_open_reader(iio, left)] + ([] if right is None else [_open_reader(iio, right)])
    fps = float(readers[0].get_meta_data().get("fps") or 25.0)
    if right is not None:
        counts = [_frame_count(r, p) for r, p in zip(readers, (left, right))]
        if counts[0] != counts[1]:
            for r in readers:
                r.close()
            raise DeepPrunerInputError(
                f"{left} has {counts[0]} frames but {right} has {counts[1]}; the two views must "
                "have one length")

    def generate() -> Iterator[tuple[np.ndarray, np.ndarray]]:
        try:
            if side_by_side:
                for frame in readers[0]:
                    half = frame.shape[1] // 2
                    yield (np.ascontiguousarray(frame[:, :half, :3]),
                           np.ascontiguousarray(frame[:, frame.shape[1] - half:, :3]))
            else:
                ends = object()
                right_frames = iter(readers[1])
                for a in readers[0]:
                    b = next(right_frames, ends)
                    if b is ends:
                        raise DeepPrunerInputError(f"{right}: ends before {left}; the two views must have one length")
                    if a.shape != b.shape:
                        raise DeepPrunerInputError(
                            f"{left} frames are {a.shape[1]}x{a.shape[0]} but {right} frames are "
                            f"{b.shape[1]}x{b.shape[0]}; the two views must have one size")
                    yield np.ascontiguousarray(a[:, :, :3]), np.ascontiguousarray(b[:, :, :3])
                if next(right_frames, ends) is not ends:
                    raise DeepPrunerInputError(f"{left}: ends before {right}; the two views must have one length")
        finally:
            for r in readers:
                r.close()

    return fps, generate()


def _even(frame: np.ndarray) -> np.ndarray:
    h, w = frame.shape[:2]
    return np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)))


@dataclass
class VideoSummary:
    """What :func:`predict_video` wrote."""

    paths: list[Path]
    frames: int
    fps: float


def predict_video(predictor: Any, out_stem: PathLike, left: PathLike, right: PathLike | None = None,
                  side_by_side: bool = False, max_disp: float = 192.0, uncertainty: bool = False,
                  seed: int = 0, progress: bool = True, stretch_color: bool = False) -> VideoSummary:
    """Predict every frame and write ``<out_stem>_disp.mp4`` (colour-mapped, 0..max_disp).

    With ``uncertainty`` also ``<out_stem>_unc.mp4`` (0..max_disp/4).  ``predictor`` is an
    :class:`deeppruner.inference.predictor.Predictor`; with ``--scale auto`` its scale is fixed
    from the first frame, and with ``stretch_color`` the colour scale's top is ``max_disp``
    over that scale (the frames' disparities reach that much further).
    """
    from .pairs import MIN_IMAGE_SIDE
    from .memory import check_predictor_memory

    iio = _imageio()
    fps, pairs = frame_pairs(left, right, side_by_side)
    stem = str(out_stem)
    targets = [Path(stem + "_disp.mp4")] + ([Path(stem + "_unc.mp4")] if uncertainty else [])
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(desc="video", unit="frame")
    frames = 0
    with contextlib.ExitStack() as stack:
        temps = [stack.enter_context(atomic_write(t)) for t in targets]
        writers = [iio.get_writer(str(t), format="FFMPEG", fps=fps, codec="libx264",
                                  macro_block_size=1, ffmpeg_log_level="error") for t in temps]
        try:
            for lf, rf in pairs:
                if frames == 0:
                    if min(lf.shape[:2]) < MIN_IMAGE_SIDE:
                        raise DeepPrunerInputError(
                            f"{left}: frames are {lf.shape[1]}x{lf.shape[0]}; both sides must be "
                            f"at least {MIN_IMAGE_SIDE} px")
                    check_predictor_memory(left, predictor, lf.shape[0], lf.shape[1])
                    fixed_scale = getattr(predictor, "fixed_scale", None)
                    if fixed_scale is not None:  # --scale auto: one scale for the whole video
                        scale = stack.enter_context(fixed_scale(lf, rf))
                        max_disp = max_disp / scale if stretch_color else max_disp
                disp, unc = predictor.predict(lf, rf, seed=seed)
                writers[0].append_data(_even(outputs.colorize_disparity(disp, max_disp)))
                if uncertainty:
                    writers[1].append_data(_even(outputs.colorize_uncertainty(unc, max_disp)))
                frames += 1
                if bar is not None:
                    bar.update(1)
        finally:
            for w in writers:
                w.close()
            if bar is not None:
                bar.close()
        if frames == 0:
            raise DeepPrunerInputError(f"{left}: video has no frames")
    return VideoSummary(targets, frames, fps)
