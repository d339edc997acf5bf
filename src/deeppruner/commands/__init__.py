"""Sub-commands of the ``deeppruner`` command line (see :mod:`deeppruner.cli`)."""
