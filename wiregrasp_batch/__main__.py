"""``python -m wiregrasp_batch``: the command-line entry point.

Ctrl-C or SIGTERM while the modules load end the process with the same one line as later on,
not a traceback: the handlers below hold from this module's first line until ``cli.main``
installs its own (the package's ``__init__`` before it imports nothing). A compiled module that
aborts the whole process when an exception is raised while it loads is loaded here, under these
handlers (which end the process at once instead of raising), before the command runs.
"""

import importlib
import os
import signal
import sys

# manifold3d, which trimesh loads: its nanobind enums call back into Python as it loads, and a
# KeyboardInterrupt raised in them ends in std::terminate. 0.01 s; --help skips it. Every
# command loads trimesh (``cli`` imports ``commands``, which imports the whole package).
_FRAGILE = ("manifold3d",)
_COMMANDS = ("plan", "run", "validate", "sweep", "bench", "replay", "report")


def _quit(signum, frame):
    what = b"terminated" if signum == signal.SIGTERM else b"interrupted"
    os.write(2, b"error: wiregrasp_batch: " + what + b"\n")
    os._exit(128 + signum)


def _preload(argv) -> None:
    """Import the fragile modules the command in ``argv`` will load (none for ``--help``)."""
    command = next((a for a in argv if not a.startswith("-")), None)
    if command not in _COMMANDS or "-h" in argv or "--help" in argv:
        return
    for name in _FRAGILE:
        try:
            importlib.import_module(name)
        except ImportError:  # not installed: nothing will load it
            pass


def _main() -> int:
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, _quit)
    _preload(sys.argv[1:])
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
