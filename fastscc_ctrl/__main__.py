"""``python -m fastscc_ctrl``: the ``fastscc-ctrl`` console script (see :mod:`fastscc_ctrl.cli`)."""

import sys

from .cli import main

__all__ = []

if __name__ == "__main__":
    sys.exit(main())
