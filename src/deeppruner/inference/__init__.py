"""The product: running a model on real pairs and writing what it predicts.

``predictor`` (Predictor, TorchPredictor), ``precision`` (``--precision``), ``loading``
(model options to a predictor), ``pairs`` (finding and checking pairs), ``memory`` (the
memory check), ``running`` (predict and save), ``outputs`` (maps, depth, PLY), ``optimize``
(inference rewrites), ``export`` (ONNX / TorchScript, OnnxPredictor), ``video`` and ``demo``.

May import: ``network``, ``data``, ``io``, ``errors``; never ``evaluation``, ``training``,
``cli``.
"""
