"""``python -m hazviz``: the ``hazviz`` command."""

import sys

from hazviz.cli import main

if __name__ == "__main__":
    sys.exit(main())
