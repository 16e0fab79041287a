"""``python -m wiregrasp_batch``: the command-line entry point.

A Ctrl-C while the modules load (before the command line runs) prints the same one line as
one later on, not a traceback: the package's ``__init__`` imports nothing heavy, and this
module imports the CLI inside the ``try``.
"""

import signal
import sys


def _main() -> int:
    try:
        from wiregrasp_batch.cli import main
    except KeyboardInterrupt:
        sys.stderr.write("error: wiregrasp_batch: interrupted\n")
        return 130
    code = main()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # exiting: a late Ctrl-C changes nothing
    return code


if __name__ == "__main__":
    sys.exit(_main())
