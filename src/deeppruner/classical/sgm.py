"""Semi-global matching (Hirschmüller, CVPR 2005 / TPAMI 2008) with a census cost, in torch.

The networks here are trained on synthetic pairs only and fail on real photographs in ways a
classical matcher does not; SGM is precise to a fraction of a pixel wherever the texture lets
it match.  The learned fusion (:mod:`deeppruner.network.fusion`) takes this map as one more
candidate, with its left-right check as the candidate's uncertainty.

* Cost: Hamming distance of ``census`` x ``census`` census transforms of the grey images
  (binary, or ternary with ``census_tolerance``), summed over a ``window`` x ``window`` box; a
  pixel whose match ``x - d`` falls left of the right image costs the maximum.  Everything after
  is integer arithmetic in these box-sum units (``p1`` and ``p2``, given per census bit, are
  multiplied by ``window ** 2`` and rounded): uint8 costs and int16 path sums move a quarter and
  half the bytes of float32.
* Aggregation: eight paths (horizontal, vertical, diagonal), each
  ``L(p, d) = C(p, d) + min(L(p-r, d), L(p-r, d+-1) + P1, min_k L(p-r, k) + P2) - min_k L(p-r, k)``;
  P2 is divided by ``1 + |I(p) - I(p-r)| / p2_gradient`` so it gives way at intensity edges.
* Disparity: winner-take-all over the summed paths, refined by a parabola through its two
  neighbours (sub-pixel).
* Left-right check: the right view's winners read from the same summed costs along their
  diagonals (as the TPAMI paper does), and ``|d_left(x) - d_right(x - d_left(x))|`` per pixel.
  Both views' winners are taken plane by plane as the sums are completed
  (:mod:`~deeppruner.classical.winners`).

All maps are (H, W), disparities in pixels of the input images.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial

import numpy as np
import torch
import torch.nn.functional as F

from .winners import RunningWinners, check_against_right, fill_from_background, subpixel_winners

__all__ = ["SGMConfig", "census_cost", "luma", "semi_global_matching"]


@dataclass(frozen=True)
class SGMConfig:
    """Settings of :func:`semi_global_matching`.

    * ``max_disparity``: disparities searched are ``0 .. max_disparity - 1`` px.
    * ``census``: odd side of the census window (5: 24 comparisons a pixel).
    * ``window``: odd side of the box the census costs are summed over (1: none).
    * ``p1``, ``p2``: penalties (in census-cost units) for a disparity change of one pixel and
      of more; ``p2_gradient``: grey-level step (0-255) that halves ``p2`` (0 keeps it fixed).
    * ``census_tolerance``: 0 for the binary census (a bit a neighbour: darker than the centre);
      above 0, a ternary one (two bits a neighbour: darker by more than this many grey levels,
      brighter by more), which sensor noise in flat regions does not flip.
    """

    max_disparity: int = 192
    census: int = 5
    window: int = 3
    p1: float = 10.0
    p2: float = 120.0
    p2_gradient: float = 8.0
    census_tolerance: float = 0.0

    def __post_init__(self) -> None:
        if (self.max_disparity < 2 or self.census < 3 or self.census % 2 == 0 or self.window < 1
                or self.window % 2 == 0 or _largest_cost(self) > torch.iinfo(torch.int16).max
                or not 0 <= self.p1 <= self.p2 or self.p2_gradient < 0 or self.census_tolerance < 0):
            raise ValueError(f"SGMConfig: max_disparity >= 2, odd census >= 3, an odd window whose "
                             f"box sums fit int16, 0 <= p1 <= p2, p2_gradient >= 0 and "
                             f"census_tolerance >= 0 are required, got {self}")


def luma(image: np.ndarray) -> torch.Tensor:
    """(H, W) float32 luma (0-255, ITU-R BT.601 weights) of an HxWx3 or HxW 8-bit image."""
    a = torch.from_numpy(np.array(image, dtype=np.float32))  # a copy: Pillow arrays are read-only
    if a.dim() == 3:
        a = a[..., 0] * 0.299 + a[..., 1] * 0.587 + a[..., 2] * 0.114
    return a


def _census_words(grey: torch.Tensor, size: int, tolerance: float = 0.0) -> np.ndarray:
    """(H, W) census words of the ``size`` x ``size`` windows (the centre left out, the border
    replicated).  Binary (``tolerance`` 0; uint32): bit k set where neighbour k is darker than
    the centre.  Ternary (uint64): bit k where it is darker by more than ``tolerance``, bit
    ``k + size ** 2 - 1`` where it is brighter by more.  Windows up to 5 x 5 fit one word."""
    r = size // 2
    h, w = grey.shape
    padded = F.pad(grey[None, None], (r, r, r, r), mode="replicate")[0, 0]
    word = torch.zeros((h, w), dtype=torch.int64 if tolerance else torch.int32)
    bits = size ** 2 - 1
    k = 0
    for dy in range(size):
        for dx in range(size):
            if (dy, dx) != (r, r):
                neighbour = padded[dy:dy + h, dx:dx + w]
                if tolerance:
                    word |= (neighbour < grey - tolerance).long() << k
                    word |= (neighbour > grey + tolerance).long() << (k + bits)
                else:
                    word |= (neighbour < grey).int() << k
                k += 1
    return word.numpy().view(np.uint64 if tolerance else np.uint32)


def _box_sum(plane: np.ndarray, size: int) -> np.ndarray:
    """Sums over ``size`` x ``size`` boxes of an (H, W) integer plane, the border replicated; a
    sum of shifted slices, rows then columns, in the plane's own dtype (the caller makes sure
    the sums fit).  The replicated borders are written into padded buffers by slicing: an index
    array over the columns made this 8x slower (a gather per element)."""
    r = size // 2
    if r == 0:
        return plane
    h, w = plane.shape
    rows = np.empty((h + 2 * r, w), dtype=plane.dtype)
    rows[r:r + h] = plane
    rows[:r] = plane[:1]
    rows[r + h:] = plane[-1:]
    columns = np.empty((h, w + 2 * r), dtype=plane.dtype)
    acc = columns[:, r:r + w]
    np.add(rows[:h], rows[1:h + 1], out=acc)
    for k in range(2, size):
        acc += rows[k:k + h]
    columns[:, :r] = acc[:, :1]
    columns[:, r + w:] = acc[:, -1:]
    out = np.add(columns[:, :w], columns[:, 1:w + 1])
    for k in range(2, size):
        out += columns[:, k:k + w]
    return out


def _census_bits(config: SGMConfig) -> int:
    """Bits of a census word: one a neighbour, two for the ternary census."""
    return (config.census ** 2 - 1) * (2 if config.census_tolerance else 1)


def _largest_cost(config: SGMConfig) -> int:
    """The largest box-summed census cost: every bit differs in every pixel of the box."""
    return _census_bits(config) * config.window ** 2


def census_cost(left: torch.Tensor, right: torch.Tensor, config: SGMConfig,
                workers: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """Matching cost of the (H, W) grey ``left`` / ``right`` images: census Hamming distances
    summed over ``config.window`` x ``config.window`` boxes, integers (uint8 while they fit,
    else int16; divide by ``window ** 2`` for the mean distance); matches left of the image
    cost the most.

    Returns the same costs in two layouts, ``(by_row, by_column)``: (H, D, W), which a scan
    down the rows reads contiguously, and (W, D, H), which a scan along the columns does.
    Both are written from each disparity's plane while it is in the cache, far cheaper than
    transposing a volume; the planes are shared out among up to ``workers`` threads.
    """
    if config.census > 5:
        raise ValueError(f"census_cost: census windows up to 5 x 5 are supported, got {config.census}")
    wl, wr = (_census_words(image, config.census, config.census_tolerance) for image in (left, right))
    h, w = wl.shape
    bits = _census_bits(config)
    dtype = np.uint8 if _largest_cost(config) <= 255 else np.int16
    by_row = np.empty((h, config.max_disparity, w), dtype=dtype)
    by_column = np.empty((w, config.max_disparity, h), dtype=dtype)

    def planes(disparities: range) -> None:
        plane = np.empty((h, w), dtype=dtype)
        for d in disparities:
            plane[:, :d] = bits
            if d < w:
                plane[:, d:] = np.bitwise_count(wl[:, d:] ^ wr[:, :w - d])
            boxed = _box_sum(plane, config.window)
            by_row[:, d] = boxed
            by_column[:, d] = boxed.T

    _run_interleaved(planes, config.max_disparity, workers)
    return torch.from_numpy(by_row), torch.from_numpy(by_column)


def _step(previous: torch.Tensor, p1: int, p2: torch.Tensor, out: torch.Tensor) -> None:
    """One step of a batch of P paths: ``min(L(d), L(d +- 1) + P1, min_k L(k) + P2) - min_k L(k)``
    of the ``previous`` path costs (P, D, N) into ``out`` (P, D, N), with ``p2`` (P, 1, N); the
    caller adds this pixel's cost."""
    best = previous.amin(1, keepdim=True)
    # min over the neighbouring disparities d - 1 and d + 1 (one of them at the ends)
    torch.minimum(previous[:, :-2], previous[:, 2:], out=out[:, 1:-1])
    out[:, 0] = previous[:, 1]
    out[:, -1] = previous[:, -2]
    out += p1
    torch.minimum(out, previous, out=out)
    torch.minimum(out, best + p2, out=out)
    out -= best


def _penalties(config: SGMConfig) -> tuple[int, torch.dtype]:
    """P1 in box-sum units (``window ** 2`` per census unit, rounded) and the integer type every
    path cost and their sum over eight paths fits: a path cost is at most the largest cost plus
    P2, the previous pixel's minimum having been taken off."""
    scale = config.window ** 2
    largest = 8 * (_largest_cost(config) + round(config.p2 * scale))
    return round(config.p1 * scale), torch.int16 if largest <= torch.iinfo(torch.int16).max else torch.int32


def _p2(grey_here: torch.Tensor, grey_before: torch.Tensor, config: SGMConfig, p1: int,
        dtype: torch.dtype) -> torch.Tensor:
    """P2 in box-sum units for steps from ``grey_before`` to ``grey_here`` pixels (any shape),
    rounded to an integer and never below ``p1`` (:func:`_penalties`' P1)."""
    p2 = torch.full_like(grey_here, config.p2 * config.window ** 2)
    if config.p2_gradient:
        p2 = p2 / (1.0 + (grey_here - grey_before).abs() / config.p2_gradient)
    return p2.round().clamp_min(p1).to(dtype)


def _run(jobs: list[Callable[[], None]], workers: int) -> None:
    """Run ``jobs`` on up to ``workers`` threads (here, in order, for one) and re-raise the first
    error.  Torch and NumPy let go of the interpreter inside each operation, so the jobs run
    side by side; each is a long chain of its own, with no step waiting on another thread's."""
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            job()
        return

    def run(job: Callable[[], None]) -> None:
        with torch.inference_mode():  # a thread-local setting: each worker enters it again
            job()

    with ThreadPoolExecutor(min(workers, len(jobs))) as pool:
        for future in [pool.submit(run, job) for job in jobs]:
            future.result()


def _run_interleaved(job: Callable[[range], None], count: int, workers: int) -> None:
    """``job`` over ``range(count)`` on up to ``workers`` threads, each taking every
    ``workers``-th index (neighbouring disparities cost about the same, so the shares do too)."""
    _run([partial(job, range(k, count, workers)) for k in range(workers)], workers)


class _SharedSum:
    """A sum several paths add into at once, slice by slice (a row, or a column), each slice
    guarded by a lock of its own.  The first path to reach a slice writes it instead of adding,
    so the sum needs no zeroed memory: zeroing the two sums took about 0.1 s at 384x1248, on one
    thread, before any path could start.  Integer sums do not depend on which path came first."""

    def __init__(self, sum_: torch.Tensor, slices: int) -> None:
        self.sum = sum_
        self._locks = [threading.Lock() for _ in range(slices)]
        self._written = [False] * slices

    def add(self, i: int, slot: torch.Tensor, values: torch.Tensor) -> None:
        """Add ``values`` to ``slot``, a view of the sum's ``i``-th slice."""
        with self._locks[i]:
            if self._written[i]:
                slot += values
            else:
                slot.copy_(values)
                self._written[i] = True


def _column_paths(by_column: torch.Tensor, p2_columns: torch.Tensor, p1: int, total_t: _SharedSum) -> None:
    """The two horizontal paths over the (W, D, H) costs, their costs added to the (D, W, H) sum:
    one batch of two, the forward path at column ``i`` and the backward one at ``W - 1 - i``.
    A step's operations are small ((D, H) a path), so one chain of batched steps, not two
    threads, is what halves the interpreter's share (two threads had run no faster than one)."""
    w, d_count, h = by_column.shape
    dtype = total_t.sum.dtype
    # the P2 of each step's two paths: into column i from i - 1, and into W - 1 - i from W - i
    # (p2_columns[x] is between columns x and x + 1); the first step's P2 is never used
    ahead = torch.arange(w)
    forward_p2 = p2_columns[(ahead - 1).clamp_min(0)]
    backward_p2 = p2_columns[(w - 1 - ahead).clamp_max(max(w - 2, 0))]
    p2_steps = torch.stack([forward_p2, backward_p2], 1)  # (W, 2, 1, H)
    state = [torch.zeros((2, d_count, h), dtype=dtype), torch.zeros((2, d_count, h), dtype=dtype)]
    for i in range(w):
        before, now = state[i % 2], state[(i + 1) % 2]
        _step(before, p1, p2_steps[i], now)
        x_back = w - 1 - i
        now[0] += by_column[i]
        now[1] += by_column[x_back]
        total_t.add(i, total_t.sum[:, i], now[0])
        total_t.add(x_back, total_t.sum[:, x_back], now[1])


def _row_paths(by_row: torch.Tensor, grey: torch.Tensor, config: SGMConfig, p1: int, forward: bool,
               total: _SharedSum) -> None:
    """The three paths from the row above (``forward``) or below, from the neighbours at ``x +
    1``, ``x`` and ``x - 1``, over the (H, D, W) costs, their costs added to the (H, D, W) sum:
    one batch of three sharing each row's costs.  Each path's state lives in a buffer one zero
    column wider on each side, so its neighbour is a view at offset ``1 - shift`` (2, 1, 0 for
    the three: one strided view of all three) and the zeros start paths at the borders (where
    the P2 read from a clamped column is never used)."""
    h, d_count, w = by_row.shape
    dtype = total.sum.dtype
    shifts = (-1, 0, 1)
    p2_rows = []
    for shift in shifts:
        before_grey = grey[:, (torch.arange(w) - shift).clamp(0, w - 1)]
        # P2 of the step into row y from y - 1 (forward) at y - 1, from y + 1 at y; the last row
        # is padding, so that a one-row image still has a (never used) first-step P2
        if forward:
            p2 = _p2(grey[1:], before_grey[:-1], config, p1, dtype)
        else:
            p2 = _p2(grey[:-1], before_grey[1:], config, p1, dtype)
        p2_rows.append(torch.cat([p2, p2.new_zeros((1, w))]))
    p2_steps = torch.stack(p2_rows, 1).unsqueeze(2)  # (H, 3, 1, W)
    state = [torch.zeros((3, d_count, w + 2), dtype=dtype), torch.zeros((3, d_count, w + 2), dtype=dtype)]
    stride = state[0].stride()
    # path k's neighbours start at column 1 - shifts[k] = 2 - k of its buffer
    neighbours = [buffer.as_strided((3, d_count, w), (stride[0] - 1, stride[1], 1), 2) for buffer in state]
    rows = range(h) if forward else range(h - 1, -1, -1)
    for i, y in enumerate(rows):
        now = state[(i + 1) % 2][:, :, 1:w + 1]
        _step(neighbours[i % 2], p1, p2_steps[(y - 1 if forward else y) if i else 0], now)
        now += by_row[y]
        total.add(y, total.sum[y], now.sum(0, dtype=dtype))  # the other direction adds to the same rows


def _aggregate(grey: torch.Tensor, grey_right: torch.Tensor, config: SGMConfig, workers: int = 1
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(H, D, W) sum of the eight paths' costs of the (H, W) grey pair's :func:`census_cost`, in
    box-sum units (integers: :func:`_penalties` gives their type), and the winners of both views,
    (H, W) int64 disparities: the left view's at x, the right view's at x (read along
    ``x_left = x_right + d``; 0 where no disparity reaches a left pixel).  A path entering the
    image starts from zero ``previous``, which makes its first ``L`` the pixel's own cost.  The
    two column paths read the costs laid out (W, D, H), the six row paths (H, D, W); the three
    batches of paths (:func:`_column_paths`, and :func:`_row_paths` down and up) run on up to
    ``workers`` threads at once, over both cost volumes and both sums.  Integer sums do not
    depend on the order they are added in, so neither does the result."""
    h, w = grey.shape
    d_count = config.max_disparity
    p1, dtype = _penalties(config)
    by_row, by_column = census_cost(grey, grey_right, config, workers)
    grey_t = grey.t().contiguous()
    # P2 of the step between columns x and x + 1 (the same both ways: it depends on |dI|)
    p2_columns = _p2(grey_t[1:], grey_t[:-1], config, p1, dtype).unsqueeze(1)
    if w == 1:
        p2_columns = p2_columns.new_zeros((1, 1, h))  # never used: a one-column image has no step
    # the column paths' sum is laid out (D, W, H): each disparity plane is then one contiguous
    # matrix, whose transpose into the (H, D, W) sum is far cheaper than a strided one
    total_t = torch.empty((d_count, w, h), dtype=dtype)
    total = torch.empty((h, d_count, w), dtype=dtype)
    rows = _SharedSum(total, h)
    # three chains: both column paths, and the three row paths of each direction
    _run([partial(_column_paths, by_column, p2_columns, p1, _SharedSum(total_t, w))]
         + [partial(_row_paths, by_row, grey, config, p1, forward, rows) for forward in (True, False)], workers)
    del by_column, by_row
    shares: list[tuple[RunningWinners, RunningWinners]] = []

    def add_planes(planes: range) -> None:
        # each plane is final once its column paths are added: both views' winners are taken
        # while it is in the cache, instead of two more passes over the volume
        left, right = RunningWinners((h, w), dtype, d_count), RunningWinners((h, w), dtype, d_count)
        for d in planes:  # plane by plane: a 2-d transpose is far cheaper than a 3-d one
            plane = total[:, d]
            plane += total_t[d].t()
            left.offer(plane, d)
            if d < w:
                right.offer(plane[:, d:], d)
        shares.append((left, right))

    _run_interleaved(add_planes, d_count, workers)
    left, right = shares[0]
    for other_left, other_right in shares[1:]:
        left.merge(other_left)
        right.merge(other_right)
    return total, left.index, right.index


def semi_global_matching(left_rgb: np.ndarray, right_rgb: np.ndarray, config: SGMConfig | None = None,
                         max_difference: float = 1.0, workers: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """SGM disparity of a rectified HxWx3 (or HxW) 8-bit pair and its left-right difference.

    Pixels failing the check (difference above ``max_difference`` px) are filled from the
    background (:func:`fill_from_background`); the difference map (H, W float32, px; up to
    ``max_disparity`` where the match leaves the image) says which.  Returns ``(disparity,
    difference)``, both float32 (H, W).  Costs are integers (P1 and P2 rounded to ``1 /
    window ** 2`` of a census unit), so the maps depend neither on the machine nor on
    ``workers``, the threads the work is shared among (default: torch's thread count).  Peak
    memory is two uint8 cost volumes and two int16 sums, about 6 * ``max_disparity`` bytes a
    pixel (1.2 kB at 192, less than the Best network's inference).  It sets torch's
    process-wide thread count to one while it runs and restores it after, so calls from several
    threads at once should share one lock (as ``deeppruner serve`` runs one inference at a time).
    """
    config = config if config is not None else SGMConfig()
    if np.shape(left_rgb) != np.shape(right_rgb):
        raise ValueError(f"semi_global_matching: images of different shapes {np.shape(left_rgb)} and "
                         f"{np.shape(right_rgb)}")
    threads = torch.get_num_threads()
    workers = threads if workers is None else workers
    if workers < 1:
        raise ValueError(f"semi_global_matching: workers must be at least 1, got {workers}")
    # Thousands of small steps: split inside each operation, every step waits for the slowest
    # thread, and on a busy machine one descheduled thread stalls them all (the demo pair took
    # 15x longer so).  So each operation runs on one thread and whole batches of paths and
    # disparity planes are shared out instead; the setting is restored afterwards.
    torch.set_num_threads(1)
    try:
        with torch.inference_mode():
            grey_l, grey_r = luma(left_rgb), luma(right_rgb)
            total, left_winners, right_winners = _aggregate(grey_l, grey_r, config, workers)
            disparity = subpixel_winners(total, left_winners)
            difference = check_against_right(disparity, right_winners, config.max_disparity)
            filled = fill_from_background(disparity, difference > max_difference)
    finally:
        torch.set_num_threads(threads)
    return filled.numpy().astype(np.float32), difference.numpy().astype(np.float32)
