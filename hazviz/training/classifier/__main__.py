"""``python -m hazviz.training.classifier``: see :mod:`hazviz.training.classifier.cli`."""

import sys

from hazviz.training.classifier.cli import main

if __name__ == "__main__":
    sys.exit(main())
