"""``python -m surgvision``: the same as the ``surgvision`` command."""

import sys

from surgvision.cli import main

if __name__ == "__main__":
    sys.exit(main())
