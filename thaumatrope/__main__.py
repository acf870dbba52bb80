"""``python -m thaumatrope``: the ``thaumatrope`` command."""

import sys

from thaumatrope.cli import main

sys.exit(main())
