"""Errors that reach the user as one line: ``error: <file>: <what is wrong>``."""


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
        super().__init__(f"{path}: {message}")
        self.path = str(path)
        self.message = message


class ParamError(ValueError):
    """A parameter is out of its valid range (raised by the frozen parameter dataclasses)."""


class SimulationError(RuntimeError):
    """The simulation could not produce trustworthy results (reported, never hidden)."""
