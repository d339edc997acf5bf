"""Exceptions raised for bad user input (files, images, checkpoints, sizes)."""

from __future__ import annotations


class DeepPrunerInputError(ValueError):
    """A user-supplied file or argument is unusable.

    The message is one line that names the offending file (or argument) and the problem;
    the command line prints it and exits with code 2.
    """
