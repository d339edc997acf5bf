"""The paper's network, one module per section, and the networks measured against it.

``features`` (3.1), ``patchmatch`` and ``warping`` (3.2 differentiable PatchMatch),
``pruning`` (3.2 confidence range), ``costvolume`` and ``aggregation`` (3.3),
``refinement`` (3.3), ``losses`` (3.4), ``model`` (the whole network), ``prediction`` (its
numpy API on images of any size, shared with ``psmnet``), ``execution`` (how it
can be run: :class:`~deeppruner.network.execution.ExecutionOptions`, stage hooks), ``config``,
``layers``, ``weights`` (checkpoints) and ``baseline`` (the full-range PSMNet-style network).

May import: nothing of ours but :mod:`deeppruner.errors` (checked by tests/test_architecture.py).
"""
