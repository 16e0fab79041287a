"""Child processes that never outlive their parent.

A sweep's workers and the CoACD subprocesses they start must go when the process that started
them goes, however it goes (SIGKILL included): an orphan would keep decomposing parts nobody
waits for, and hold multiprocessing's resource tracker open. On Linux the kernel kills the child
when its parent exits (``prctl(PR_SET_PDEATHSIG, SIGKILL)``); everywhere, a daemon thread also
polls the parent's pid once a second, which covers other systems and a parent gone before the
``prctl`` took effect.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

PARENT_PID_ENV = "WIREGRASP_PARENT_PID"
"""Environment variable giving a child started by ``subprocess`` the pid it must not outlive."""

_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _set_pdeathsig() -> bool:
    """Ask the Linux kernel for SIGKILL when the parent exits; False where unavailable."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent_pid: int, period_s: float) -> None:
    while True:
        if os.getppid() != parent_pid:
            os._exit(1)
        time.sleep(period_s)


def die_with_parent(parent_pid: int | None = None, period_s: float = 1.0) -> None:
    """Make the calling process end when ``parent_pid`` (default: its parent now) ends.

    Parameters
    ----------
    parent_pid : int, optional
        The parent's pid as the parent saw it; if this process has already been re-parented
        (the parent died while it started), it exits at once.
    period_s : float
        Interval of the polling thread, s.
    """
    parent = os.getppid() if parent_pid is None else int(parent_pid)
    _set_pdeathsig()
    if os.getppid() != parent:  # the parent died before the prctl above
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent, period_s), daemon=True,
                     name="wiregrasp-parent-watch").start()


def die_with_parent_from_env() -> None:
    """:func:`die_with_parent` for a child given its parent's pid in ``PARENT_PID_ENV``."""
    pid = os.environ.get(PARENT_PID_ENV)
    if pid and pid.isdigit():
        die_with_parent(int(pid))


def child_env() -> dict:
    """The environment for a subprocess that calls :func:`die_with_parent_from_env`."""
    return {**os.environ, PARENT_PID_ENV: str(os.getpid())}
