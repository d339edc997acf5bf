"""The product: running a model on real pairs and writing what it predicts.

``predictor`` (Predictor, TorchPredictor, FilteredPredictor), ``precision`` (``--precision``),
``filtering`` (``--filter``: the weighted median after the network), ``fusing`` (``--filter
fusion``), ``planes`` (``--planes``: robust planes over weakly textured regions), ``alignment``
(``--vertical-align``: a pair's vertical misalignment, measured and corrected), ``loading`` (model
options to a predictor), ``pairs`` (finding and checking pairs), ``memory`` (the memory
check), ``running`` (predict and save), ``outputs`` (maps, depth, PLY), ``optimize``
(inference rewrites), ``export`` (ONNX / TorchScript, OnnxPredictor), ``video`` and ``demo``.

May import: ``network``, ``data``, ``io``, ``errors``; never ``evaluation``, ``training``,
``cli``.

:data:`DEFAULT_PRECISION` is what ``--precision auto`` (the default) means on this machine's
CPU: ``"bf16"`` with AVX512-BF16 / AMX, else ``"fp32"`` (see :mod:`.precision`;
:func:`resolve_precision` resolves it for any device).
"""

from .precision import DEFAULT_PRECISION, PRECISIONS, resolve_precision

__all__ = ["DEFAULT_PRECISION", "PRECISIONS", "resolve_precision"]
