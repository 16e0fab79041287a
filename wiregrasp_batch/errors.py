"""Errors that reach the user as one line: ``error: <file>: <what is wrong>``."""


def one_line(text) -> str:
    """``text`` as one line: the lines of a library's message (SQLite's integrity check,
    MuJoCo's compiler, Ray) joined by '; ', blank ones dropped."""
    return "; ".join(ln.strip() for ln in str(text).splitlines() if ln.strip())


class InputError(Exception):
    """Bad input file or bad parameter; the CLI prints one line and exits with status 2.

    Parameters
    ----------
    path : str
        The file (or option) the problem belongs to.
    message : str
        What is wrong, in words a user can act on.
    """

    def __init__(self, path, message):
        message = one_line(message)
        super().__init__(f"{path}: {message}")
        self.path = str(path)
        self.message = message


class OutputError(Exception):
    """An output cannot be written (a full disk, a read-only folder); the CLI prints one line
    and exits with status 1.

    Parameters
    ----------
    path : str
        The file that could not be written.
    message : str
        What went wrong, SQLite's or the system's own words included.
    """

    def __init__(self, path, message):
        message = one_line(message)
        super().__init__(f"{path}: {message}")
        self.path = str(path)
        self.message = message


class ParamError(ValueError):
    """A parameter is out of its valid range (raised by the frozen parameter dataclasses)."""


class SimulationError(RuntimeError):
    """The simulation could not produce trustworthy results (reported, never hidden)."""
