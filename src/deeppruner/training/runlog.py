"""The run's logs: a JSON-lines file and TensorBoard, written by rank 0."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..io import atomic_write

LOG_NAME = "log.jsonl"


class RunLog:
    """Rank-0 sinks: a JSON-lines log (always) and TensorBoard (when the package is installed)."""

    def __init__(self, out: Path, enabled: bool, resume_step: int | None) -> None:
        self.enabled = enabled
        self.path = out / LOG_NAME
        self.writer = None
        self.note: str | None = None
        if not enabled:
            return
        out.mkdir(parents=True, exist_ok=True)
        if resume_step is not None and self.path.exists():
            # Forget what the killed run logged after its last checkpoint: those steps rerun.
            kept = [line for line in self.path.read_text(encoding="utf-8").splitlines()
                    if line.strip() and _json_step(line) <= resume_step]
            with atomic_write(self.path) as tmp:
                tmp.write_text("".join(line + "\n" for line in kept), encoding="utf-8")
        elif resume_step is None and self.path.exists():
            self.path.unlink()
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            self.note = ("TensorBoard logging off: the 'tensorboard' package is not installed "
                         "(pip install tensorboard); the JSON-lines log is still written")
        else:
            self.writer = SummaryWriter(str(out / "tensorboard"),
                                        purge_step=resume_step + 1 if resume_step is not None else None)

    def record(self, entry: Mapping[str, Any]) -> None:
        """Append one entry to ``log.jsonl`` and its numbers to TensorBoard (main process only)."""
        if not self.enabled:
            return
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(dict(entry), sort_keys=True) + "\n")
        if self.writer is not None:
            step = int(entry["step"])
            for key, value in entry.items():
                if key not in ("step", "epoch", "kind") and isinstance(value, (int, float)):
                    self.writer.add_scalar(f"{entry.get('kind', 'train')}/{key}", value, step)

    def images(self, step: int, images: Mapping[str, np.ndarray]) -> None:
        """Write (H, W, 3) uint8 images to TensorBoard at ``step``, if it is installed."""
        if self.enabled and self.writer is not None:
            for key, rgb in images.items():
                self.writer.add_image(key, rgb, step, dataformats="HWC")

    def close(self) -> None:
        """Flush and close the TensorBoard writer."""
        if self.writer is not None:
            self.writer.close()


def _json_step(line: str) -> int:
    try:
        return int(json.loads(line).get("step", 0))
    except (ValueError, AttributeError):
        return 1 << 62
