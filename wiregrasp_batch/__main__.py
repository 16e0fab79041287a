"""``python -m wiregrasp_batch``: the command-line entry point.

Ctrl-C or SIGTERM while the modules load (before the command line runs) end the process with
the same one line as later on, not a traceback: the handlers below hold from this module's
first line until ``cli.main`` installs its own (the package's ``__init__`` before it imports
nothing).
"""

import os
import signal
import sys


def _quit(signum, frame):
    what = b"terminated" if signum == signal.SIGTERM else b"interrupted"
    os.write(2, b"error: wiregrasp_batch: " + what + b"\n")
    os._exit(128 + signum)


def _main() -> int:
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, _quit)
    from wiregrasp_batch.cli import main

    code = main()  # with its own handlers, and these again after it
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # exiting: a late Ctrl-C changes nothing
    if code in (128 + signal.SIGINT, 128 + signal.SIGTERM):
        # Interrupted (and told so): exit with that status now. CPython would turn it into
        # death by SIGINT if the Ctrl-C had passed through code it ran from C (an import).
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


if __name__ == "__main__":
    sys.exit(_main())
