"""``deeppruner serve``: disparity, uncertainty, depth and point clouds over HTTP, and a web page.

:func:`create_app` (in :mod:`deeppruner.serve.app`) builds the ASGI application around a loaded
predictor; ``deeppruner serve`` runs it on uvicorn.  Needs the ``serve`` extra.
"""

from .app import ServeSettings, create_app

__all__ = ["ServeSettings", "create_app"]
