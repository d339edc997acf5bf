"""Training: the paper's recipe, resumable checkpoints and multi-GPU / multi-node DDP.

``config`` (TrainConfig, schedules), ``feeding`` (SeededItems, EpochSampler),
``distributed`` (torchrun / DDP set-up), ``checkpoints`` (names, RNG states), ``runlog``
(JSON lines, TensorBoard) and ``trainer`` (the loop, :func:`~deeppruner.training.trainer.train`).

May import: ``network``, ``data``, ``evaluation`` (metrics), ``inference`` (colour maps),
``io``, ``errors``; never ``cli``.
"""
