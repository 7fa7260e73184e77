"""``python -m verifier``: see ``verifier.cli.main``."""

import sys

from verifier.cli.main import main

if __name__ == "__main__":
    sys.exit(main())
