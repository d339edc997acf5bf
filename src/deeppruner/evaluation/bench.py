"""Timing and peak-memory measurement of DeepPruner and the full-range baseline.

One measurement is described by a :class:`BenchSpec` and run by :func:`run_spec` (in this
process) or :func:`run_isolated` (in a fresh spawned process, so that peak memory and the
allocator state of one model do not leak into the next).  Per-stage times (the paper's
Table 3 rows) come from a :class:`StageTimer` registered with the model's ``register_stage_hook``:
the model's own forward is timed, nothing is re-implemented here.

Peak memory on the CPU is the growth of the process's resident-set high-water mark (VmHWM)
over the resident set once the model and inputs exist; the mark is reset through
``/proc/self/clear_refs`` where the kernel allows it.  On CUDA it is
``max_memory_allocated`` over the memory allocated before the first forward.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import time
from collections import defaultdict
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Sequence

import torch

from ..network.config import DEFAULT_PRESET

STAGES: tuple[str, ...] = ("feature_extraction", "patch_match_1", "confidence_range", "patch_match_2",
                           "cost_aggregation", "refinement")
# Table order of every stage name (DeepPruner's, then PSMNet's own: cost_volume, regression).
STAGE_ORDER: tuple[str, ...] = STAGES[:4] + ("cost_volume",) + STAGES[4:] + ("regression",)


class StageTimer:
    """Wall-clock time (and optionally peak resident memory) of named stages over several passes.

    Attach as ``model.register_stage_hook(StageTimer(sync).stage)``; each ``with timer.stage(name)`` block
    appends one duration (seconds).  ``sync`` (e.g. ``torch.cuda.synchronize``) runs before
    each clock read so asynchronous devices are timed correctly.  With ``track_memory`` (CPU,
    Linux) the resident-set high-water mark is reset when a stage starts and read when it
    ends, so ``peak_kib[name]`` is the largest resident set seen during that stage.
    """

    def __init__(self, sync: Callable[[], None] | None = None, track_memory: bool = False) -> None:
        self.sync = sync or (lambda: None)
        self.track_memory = track_memory and _reset_peak_rss()
        self.times: dict[str, list[float]] = defaultdict(list)
        self.peak_kib: dict[str, int] = {}

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time the enclosed block under ``name``."""
        self.sync()
        if self.track_memory:
            _reset_peak_rss()
        start = time.perf_counter()
        try:
            yield
        finally:
            self.sync()
            self.times[name].append(time.perf_counter() - start)
            if self.track_memory:
                peak = _read_status_kb("VmHWM") or 0
                self.peak_kib[name] = max(self.peak_kib.get(name, 0), peak)

    def clear(self) -> None:
        """Forget all recorded durations (e.g. after the warm-up)."""
        self.times.clear()

    def medians(self) -> dict[str, float]:
        """Median duration of each stage, in seconds."""
        return {name: statistics.median(ts) for name, ts in self.times.items()}


@dataclass(frozen=True)
class BenchSpec:
    """One benchmark measurement.

    ``network`` is ``"deeppruner"``, ``"full-range"`` (:class:`~deeppruner.network.baseline.FullRangeBaseline`
    on the preset's features and scale) or ``"psmnet"`` (:class:`~deeppruner.network.psmnet.PSMNet`,
    the preset is ignored).  ``plain`` measures the unmodified model with the
    reference warping kernels; otherwise :func:`~deeppruner.inference.optimize.optimize_for_inference`
    is applied with ``channels_last`` and ``precision`` (``"fp32"`` or ``"bf16"``).
    """

    preset: str = DEFAULT_PRESET
    network: str = "deeppruner"
    height: int = 384
    width: int = 1248
    threads: int = 2
    device: str = "cpu"
    repeat: int = 3
    warmup: int = 1
    plain: bool = False
    precision: str = "fp32"
    channels_last: bool = True
    seed: int = 0
    roofline: bool = False

    def name(self) -> str:
        """The network measured: ``PRESET NETWORK``, or ``psmnet``."""
        return "psmnet" if self.network == "psmnet" else f"{self.preset} {self.network}"

    def label(self) -> str:
        """Short name for tables."""
        mode = "plain" if self.plain else f"opt-{self.precision}" + ("" if self.channels_last else "-nchw")
        return f"{self.name()} {mode}"


def _read_status_kb(field: str) -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _reset_peak_rss() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def build_model(spec: BenchSpec) -> torch.nn.Module:
    """The (optionally optimised) eval-mode network a spec measures, on its device."""
    from ..inference.optimize import optimize_for_inference
    from ..network.baseline import FullRangeBaseline
    from ..network.config import DeepPrunerConfig
    from ..network.model import DeepPruner
    from ..network.psmnet import PSMNet

    torch.manual_seed(spec.seed)
    if spec.network == "psmnet":
        model: torch.nn.Module = PSMNet()
    elif spec.network == "deeppruner":
        model = DeepPruner(DeepPrunerConfig.preset(spec.preset))
    elif spec.network == "full-range":
        model = FullRangeBaseline(DeepPrunerConfig.preset(spec.preset))
    else:
        raise ValueError(f"unknown network {spec.network!r}")
    model = model.to(spec.device).eval()
    if spec.plain:
        return model.with_execution(reference_kernels=True)
    if spec.precision not in ("fp32", "bf16"):
        raise ValueError(f"precision must be fp32 or bf16, got {spec.precision!r}")
    dtype = torch.bfloat16 if spec.precision == "bf16" else torch.float32
    return optimize_for_inference(model, channels_last=spec.channels_last, dtype=dtype)


def run_spec(spec: BenchSpec) -> dict[str, Any]:
    """Measure one spec in this process; returns a JSON-ready dict (times in seconds, memory in MiB)."""
    torch.set_num_threads(spec.threads)
    cuda = spec.device.startswith("cuda")
    sync = torch.cuda.synchronize if cuda else None
    model = build_model(spec)
    gen = torch.Generator().manual_seed(spec.seed)
    left = torch.randn(1, 3, spec.height, spec.width, generator=gen).to(spec.device)
    right = torch.randn(1, 3, spec.height, spec.width, generator=gen).to(spec.device)
    if cuda:
        torch.cuda.reset_peak_memory_stats()
        mem_before = torch.cuda.memory_allocated()
    else:
        rss_before = _read_status_kb("VmRSS")
        reset_ok = _reset_peak_rss()
    # Per-stage memory resets the process high-water mark, so the overall peak is the
    # largest stage peak (stages cover the whole forward pass).
    timer = StageTimer(sync, track_memory=not cuda)
    model.register_stage_hook(timer.stage)
    totals: list[float] = []
    with torch.inference_mode():
        for index in range(spec.warmup + spec.repeat):
            if index == spec.warmup:
                timer.clear()
            if sync:
                sync()
            start = time.perf_counter()
            model(left, right)
            if sync:
                sync()
            if index >= spec.warmup:
                totals.append(time.perf_counter() - start)
    if cuda:
        peak_mib = (torch.cuda.max_memory_allocated() - mem_before) / 2**20
        memory_method = "cuda max_memory_allocated"
    else:
        hwm = max([_read_status_kb("VmHWM") or 0, *timer.peak_kib.values()])
        peak_mib = (hwm - rss_before) / 1024 if hwm and rss_before is not None else float("nan")
        memory_method = "VmHWM - VmRSS" + (" (reset via clear_refs)" if reset_ok else " (fresh process)")
    ordered = sorted(totals)
    flops: dict[str, int] = {}
    if spec.roofline:
        from .roofline import count_stage_flops

        flops = count_stage_flops(build_model(dataclasses.replace(spec, plain=True)), left, right)
    return {
        "spec": dataclasses.asdict(spec),
        "label": spec.label(),
        "times_s": totals,
        "median_s": statistics.median(totals),
        "min_s": ordered[0],
        "max_s": ordered[-1],
        "stages_s": timer.medians(),
        "peak_memory_mib": peak_mib,
        "stage_peak_memory_mib": {k: (v - rss_before) / 1024 for k, v in timer.peak_kib.items()}
        if not cuda and rss_before is not None else {},
        "memory_method": memory_method,
        "stage_flops": flops,
    }


def _worker(spec: BenchSpec, env: dict[str, str] | None = None) -> dict[str, Any]:
    proc = subprocess.run([sys.executable, "-m", "deeppruner.evaluation.bench", json.dumps(dataclasses.asdict(spec))],
                          capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark worker for {spec.label()} failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run_isolated(spec: BenchSpec, memory_pass: bool = True) -> dict[str, Any]:
    """:func:`run_spec` in fresh Python processes: one for the timings, one for peak memory.

    glibc keeps freed heap memory mapped, so in the timing process the resident set also
    counts tensors that are already dead.  The memory pass (CPU only, one forward) runs with
    a fixed ``MALLOC_MMAP_THRESHOLD_`` so that every large tensor is its own mapping, returned
    when freed: its high-water mark is the peak of live memory.  Page faults make that mode
    slower, which is why it does not time anything.  ``peak_rss_timing_mib`` keeps the
    timing process's own (allocator-inflated) figure.
    """
    result = _worker(spec)
    if memory_pass and not spec.device.startswith("cuda"):
        env = dict(os.environ, MALLOC_MMAP_THRESHOLD_="65536")
        memory = _worker(dataclasses.replace(spec, repeat=1, warmup=0, roofline=False), env)
        result["peak_rss_timing_mib"] = result["peak_memory_mib"]
        result["peak_memory_mib"] = memory["peak_memory_mib"]
        result["stage_peak_memory_mib"] = memory["stage_peak_memory_mib"]
        result["memory_method"] = "VmHWM - VmRSS, separate one-pass process with MALLOC_MMAP_THRESHOLD_=65536"
    return result


def run_interleaved(specs: Sequence[BenchSpec], rounds: int = 1,
                    runner: Callable[[BenchSpec], dict[str, Any]] = run_isolated) -> list[dict[str, Any]]:
    """Measure every spec ``rounds`` times, alternating specs, and merge the rounds.

    Alternating the specs spreads slow phases of a shared, noisy machine over all of them, so
    their ratios stay meaningful.  Merged results keep all times; stages are medians of the
    per-round medians and peak memory the largest seen.
    """
    per_spec: list[list[dict[str, Any]]] = [[] for _ in specs]
    for _ in range(rounds):
        for index, spec in enumerate(specs):
            per_spec[index].append(runner(spec))
    merged = []
    for results in per_spec:
        first = dict(results[0])
        times = [t for r in results for t in r["times_s"]]
        ordered = sorted(times)
        first.update(times_s=times, median_s=statistics.median(times), min_s=ordered[0], max_s=ordered[-1],
                     peak_memory_mib=max(r["peak_memory_mib"] for r in results),
                     stages_s={k: statistics.median(r["stages_s"][k] for r in results if k in r["stages_s"])
                               for k in results[0]["stages_s"]})
        merged.append(first)
    return merged


def format_table(results: Sequence[dict[str, Any]], reference: dict[str, Any] | None = None) -> str:
    """Plain-text table: median time, spread, peak memory, ratios to ``reference``, stage times.

    ``speed/ref`` is how many times faster than ``reference`` a row is, ``mem/ref`` its peak
    memory as a fraction of the reference's.
    """
    lines = [f"{'measurement':<40} {'median s':>9} {'min-max s':>13} {'peak MiB':>9} {'speed/ref':>9} "
             f"{'mem/ref':>9}"]
    for r in results:
        speed = mem = ""
        if reference is not None and r is not reference:
            speed = f"{reference['median_s'] / r['median_s']:.2f}"
            if reference["peak_memory_mib"] > 0:
                mem = f"{r['peak_memory_mib'] / reference['peak_memory_mib']:.3f}"
        lines.append(f"{r['label']:<40} {r['median_s']:>9.3f} {r['min_s']:>6.2f}-{r['max_s']:<6.2f} "
                     f"{r['peak_memory_mib']:>9.1f} {speed:>9} {mem:>9}")
    lines.append("")
    names = [s for s in STAGE_ORDER if any(s in r["stages_s"] for r in results)]
    names += sorted({s for r in results for s in r["stages_s"]} - set(names))
    short = [r["label"].replace("deeppruner", "pruned").replace("full-range", "full").replace("-kitti", "")
             .replace("-sceneflow", "-sf") for r in results]
    width = max(17, *(len(label) for label in short))
    lines.append(f"{'stage (median ms)':<22} " + " ".join(f"{label:>{width}}" for label in short))
    for name in names:
        cells = [f"{1000 * r['stages_s'][name]:>{width}.1f}" if name in r["stages_s"] else f"{'-':>{width}}"
                 for r in results]
        lines.append(f"{name:<22} " + " ".join(cells))
    return "\n".join(lines)


if __name__ == "__main__":
    # Worker of run_isolated: one spec as JSON in, one result as JSON (last stdout line) out.
    print(json.dumps(run_spec(BenchSpec(**json.loads(sys.argv[1])))))
