"""This CPU's measured peaks: fp32 / bf16 GEMM (``torch.mm``) and 3x3 convolution (channels-last).

The same microbenchmark ``deeppruner benchmark --roofline`` runs beside the networks (see
:mod:`deeppruner.evaluation.roofline`).  Usage: ``python benchmarks/peak.py [--threads 2]
[--gemm-size 2048] [--repeat 5]``; prints GFLOP/s, best of ``--repeat`` calls.
"""

from __future__ import annotations

import argparse
import sys

from deeppruner.evaluation.roofline import format_peaks, measure_peaks


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--gemm-size", type=int, default=2048)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)
    print(format_peaks(measure_peaks(args.threads, args.gemm_size, args.repeat)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
