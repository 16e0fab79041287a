"""``python -m wiregrasp_batch``: the command-line entry point.

Ctrl-C or SIGTERM while the modules load end the process with the same one line as later on,
not a traceback: the handlers below hold from this module's first line until ``cli.main``
installs its own (the package's ``__init__`` before it imports nothing), and again from its
return to the process's end (:func:`_exit`), so that a signal at any moment, the last ones
included, gives its line and status. A compiled module that aborts the whole process when an
exception is raised while it loads is loaded here, under these handlers (which end the process
at once instead of raising), before the command runs.
"""

import atexit
import contextlib
import importlib
import os
import signal
import sys

# manifold3d, which trimesh loads: its nanobind enums call back into Python as it loads, and a
# KeyboardInterrupt raised in them ends in std::terminate. 0.01 s; --help skips it. Every
# command loads trimesh (``cli`` imports ``commands``, which imports the whole package).
_FRAGILE = ("manifold3d",)
_COMMANDS = ("plan", "run", "validate", "sweep", "bench", "replay", "report")
_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _end(path: str, signum: int):
    """Say the signal's line (naming ``path``) and end the process with its status now."""
    what = b"terminated" if signum == signal.SIGTERM else b"interrupted"
    os.write(2, b"error: " + os.fsencode(path).replace(b"\n", b"\\n") + b": " + what + b"\n")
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


def _exit(code: int, path: str):
    """End the process with ``code``, or as interrupted where a signal comes while it ends.

    The exit handlers run and the output is flushed under this module's handlers (a signal
    then says its line and ends the process at once); then, with SIGINT and SIGTERM held back,
    one that came in the last instants is said, and the process ends (``os._exit``): nothing
    runs after that last look, where CPython's own finalisation would let a signal go unsaid
    (it resets the handlers, and runs no Python handler once it tears the modules down). A
    command that was interrupted, and said so, ends with its status, a second signal
    ignored."""
    if code in (128 + s for s in _SIGNALS):
        for signum in _SIGNALS:
            signal.signal(signum, signal.SIG_IGN)
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):  # a closed pipe: nothing more to say there
            stream.flush()
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_BLOCK, set(_SIGNALS))
        came = signal.sigpending() & set(_SIGNALS)
        if came and code not in (128 + s for s in _SIGNALS):
            _end(path, signal.SIGTERM if signal.SIGTERM in came else signal.SIGINT)
    os._exit(code)


def main() -> None:
    """The console entry point: ``cli.main`` between this module's handlers."""
    where = ["wiregrasp_batch"]  # what the lines name: ``cli.main`` sets it once parsed
    for signum in _SIGNALS:
        signal.signal(signum, lambda signum, frame: _end(where[0], signum))
    _preload(sys.argv[1:])
    from wiregrasp_batch.cli import main as cli_main

    try:
        code = cli_main(where=where)  # with its own handlers, and these again after it
    except SystemExit as e:  # argparse: --help, --version, a usage error (said already)
        code = e.code if isinstance(e.code, int) else int(e.code is not None)
    _exit(code, where[0])


if __name__ == "__main__":
    main()
