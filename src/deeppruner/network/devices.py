"""Checking a ``--device`` option before anything runs on it."""

from __future__ import annotations

import re

import torch

from ..errors import DeepPrunerInputError

_DEVICE = re.compile(r"\A(cpu|cuda)(?::(\d+))?\Z")


def check_device(device: str | torch.device | None, option: str = "--device") -> str:
    """Return ``device`` as text if it is ``cpu``, ``cuda`` or ``cuda:N`` and usable here.

    Anything else (``tpu``, ``cuda`` without CUDA, ``cuda:3`` on a one-GPU machine) is a
    one-line :class:`DeepPrunerInputError` naming the option, so nothing silently runs on
    another device than the one asked for.
    """
    text = str(device)
    match = _DEVICE.match(text)
    if match is None:
        raise DeepPrunerInputError(f"{option} {text}: unknown device; choose cpu, cuda or cuda:N")
    if match.group(1) == "cuda":
        if not torch.cuda.is_available():
            raise DeepPrunerInputError(f"{option} {text}: CUDA is not available on this machine")
        index = int(match.group(2) or 0)
        if index >= torch.cuda.device_count():
            raise DeepPrunerInputError(
                f"{option} {text}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    return text
