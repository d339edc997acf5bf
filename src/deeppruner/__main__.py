"""``python -m deeppruner`` runs the command line (also what ``torchrun -m deeppruner`` needs)."""

import sys

from .cli import main

sys.exit(main())
