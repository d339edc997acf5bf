"""Notes a predictor issues about a pair: what it found and did beyond predicting.

A wrapper that changes what runs for a pair (``--vertical-align auto`` resampling the right
view, ``--scale auto`` shrinking both) says so with a :class:`PredictionNote`, a warning that
``predict`` prints as a ``note:`` line, ``evaluate`` counts and ``serve`` returns in its
``X-Notes`` header.  :func:`prediction_notes` collects them around a prediction.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["PredictionNote", "prediction_notes"]


class PredictionNote(UserWarning):
    """Base of the notes a predictor issues about one pair (its subclasses say which kind)."""


@contextmanager
def prediction_notes() -> Iterator[list[PredictionNote]]:
    """Collect every :class:`PredictionNote` issued inside the block (each one, not only the
    first per place) into the yielded list, filled when the block ends (``str(note)`` is its
    message); any other warning is issued again unchanged."""
    notes: list[PredictionNote] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", PredictionNote)
        yield notes
    for w in caught:
        if isinstance(w.message, PredictionNote):
            notes.append(w.message)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
