"""``python -m wiregrasp_batch``: the command-line entry point.

Ctrl-C or SIGTERM while the modules load end the process with the same one line as later on,
not a traceback: the handlers below hold from this module's first line until ``cli.main``
installs its own (the package's ``__init__`` before it imports nothing). The third-party
modules a command needs are loaded here, under these handlers, because some of them (compiled
extensions calling back into Python as they load) abort the process if an exception is raised
inside them; a signal then ends the process at once instead.
"""

import importlib
import os
import signal
import sys

# The compiled third-party modules each command imports (``--help`` loads none of them).
_MODULES = {"plan": ("numpy", "cv2", "trimesh"),
            "run": ("numpy", "cv2", "trimesh", "mujoco"),
            "validate": ("numpy", "cv2", "trimesh", "mujoco"),
            "sweep": ("numpy", "cv2", "trimesh", "mujoco"),
            "bench": ("numpy", "cv2", "trimesh", "mujoco")}


def _quit(signum, frame):
    what = b"terminated" if signum == signal.SIGTERM else b"interrupted"
    os.write(2, b"error: wiregrasp_batch: " + what + b"\n")
    os._exit(128 + signum)


def _preload(argv) -> None:
    """Import the modules the command in ``argv`` will need (none for ``--help``)."""
    command = next((a for a in argv if not a.startswith("-")), None)
    if "-h" in argv or "--help" in argv:
        return
    for name in _MODULES.get(command, ()):
        try:
            importlib.import_module(name)
        except ImportError:  # the command says what is missing, when it needs it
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
