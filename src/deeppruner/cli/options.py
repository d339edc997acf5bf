"""Options shared by several sub-commands of the ``deeppruner`` command line."""

from __future__ import annotations

from typing import Any


def add_precision_option(parser: Any, default: str | None = "fp32") -> None:
    """The ``--precision`` option shared by predict, evaluate and demo.

    ``default=None`` lets a command tell an explicit ``--precision`` from the default (fp32).
    """
    parser.add_argument("--precision", default=default, choices=("exact", "fp32", "bf16"),
                        help="exact: the official code's float operations (equal to the reference "
                             "fixtures); fp32 (default): optimised float32 kernels, the same up to "
                             "rounding (about 1.7-2x faster on a CPU); bf16: bfloat16 convolutions, "
                             "about 3x faster again on CPUs with AMX / AVX512-BF16, slightly "
                             "different outputs")
