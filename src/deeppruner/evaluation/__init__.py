"""Measurement: metrics, evaluation over data sets and the speed / memory benchmark.

``metrics`` (EPE, D1, bad-N, sparsification / AUSE), ``evaluate`` (a predictor over a data
set, reports) and ``bench`` (timing and peak memory, the paper's Table 3).

May import: ``inference``, ``network``, ``data``, ``io``, ``errors``; never ``training``,
``cli``.
"""
