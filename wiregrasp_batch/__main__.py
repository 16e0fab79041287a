"""``python -m wiregrasp_batch``: the command-line entry point."""

import sys

from wiregrasp_batch.cli import main

if __name__ == "__main__":
    sys.exit(main())
