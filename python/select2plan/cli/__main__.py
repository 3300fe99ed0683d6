"""``python -m select2plan.cli``: the same as the ``select2plan`` script."""

import sys

from select2plan.cli import main

if __name__ == "__main__":
    sys.exit(main())
