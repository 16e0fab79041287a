"""Writing files: every output of the package goes through :func:`write_atomic`.

A file is written to a temporary file in its own folder and renamed over the target, so a kill
never leaves half a file, and a symbolic link planted at the target is replaced, never written
through. The temporary file is created with ``O_EXCL | O_NOFOLLOW`` and mode 0666 less the
user's umask (0644 by default), as ``open`` would create it, and it and the rename are made in
the one folder opened (by its descriptor). :func:`make_dir` makes the folders the package owns
inside an output folder, walking them by their descriptors and refusing a link among them;
:func:`open_lock` opens the lock file of a sweep without following a link;
:func:`output_path` checks a name made from a file's content; :func:`write_json_atomic` writes
JSON through :func:`write_atomic`. An ``OSError`` raised here names the file
(``e.filename``), so that a full disk says where it happened. :func:`as_text` is a file name
as text that can be printed and stored.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import secrets
import shutil
import stat

from wiregrasp_batch.errors import InputError

_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
_DIRECTORY = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0) | _CLOEXEC


def as_text(value):
    """``value`` as printable, storable UTF-8 text: a str from a non-UTF-8 file name
    (surrogate escapes) gets its bytes as ``\\xNN``; anything else is returned unchanged."""
    if not isinstance(value, str):
        return value
    try:
        raw = value.encode("utf-8", "surrogateescape")
    except UnicodeEncodeError:  # a lone surrogate that no file name decodes to
        raw = value.encode("utf-8", "backslashreplace")
    return raw.decode("utf-8", "backslashreplace")


def _naming(e: OSError, path: str, *own) -> OSError:
    """``e`` with ``path`` as its file name where it has none (a write on a descriptor), or
    has one of ``own`` (a name relative to a folder's descriptor)."""
    named = e.filename is not None and e.filename not in own
    return OSError(e.errno, e.strerror, e.filename if named else path)


def write_atomic(path, content, text: bool = False) -> None:
    """Write ``content`` to ``path`` atomically; its folder is made if missing.

    Parameters
    ----------
    path : str or os.PathLike
        The file to write. A link there is replaced by the file, never followed.
    content : bytes, str or callable
        The bytes; a str is written as UTF-8; a callable is given the open file (binary, or
        text with ``text``: UTF-8, no newline translation) and writes into it.
    text : bool
        Whether a callable ``content`` writes text.

    Raises
    ------
    OSError
        The file cannot be written (its ``filename`` is ``path``); nothing is left behind.
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    name = os.path.basename(path)
    try:
        os.makedirs(folder, exist_ok=True)
        dir_fd = os.open(folder, _DIRECTORY)
    except OSError as e:
        raise _naming(e, folder) from None
    try:  # the temporary file and the rename in the one folder opened
        fd, tmp = _create_temporary(dir_fd, folder, name)
        try:
            with os.fdopen(fd, "wb") as f:
                if callable(content):
                    if text:
                        t = io.TextIOWrapper(f, encoding="utf-8", newline="")
                        content(t)
                        t.flush()
                        t.detach()  # ``f`` is closed by its own ``with``
                    else:
                        content(f)
                else:
                    f.write(content.encode("utf-8") if isinstance(content, str) else content)
            os.replace(tmp, name, src_dir_fd=dir_fd, dst_dir_fd=dir_fd)
        except BaseException as e:
            with contextlib.suppress(OSError):
                os.unlink(tmp, dir_fd=dir_fd)
            if isinstance(e, OSError):
                raise _naming(e, path, tmp, name) from None
            raise
    finally:
        os.close(dir_fd)


def write_json_atomic(path, obj) -> None:
    """Write JSON through a temporary file and rename (:func:`write_atomic`): a kill never
    leaves half a file, and a link at ``path`` is replaced, never written through. The text
    is :func:`json_chunks`', streamed."""

    def write(f):
        for chunk in json_chunks(obj):
            f.write(chunk)
        f.write("\n")

    write_atomic(path, write, text=True)


def _number(v) -> bool:
    return v is None or isinstance(v, (bool, int, float))


def _flat(v) -> bool:
    return not isinstance(v, (list, dict)) or (isinstance(v, list) and not any(
        isinstance(x, (list, dict)) for x in v))


def json_chunks(obj, pad: str = "", rows_per_chunk: int = 1 << 16):
    """``obj`` as JSON text, in pieces: indented by one space a level, each list of plain
    values on one line (a position, a direction) and each row of a list of number rows (a
    quadruple) on a line of its own. As readable as ``indent=1``, half the size, and for the
    million quadruples a plan may hold several times faster to write (the rows go through the
    C encoder, ``rows_per_chunk`` at a time, so memory holds one chunk's text, not the
    file's)."""
    inner = pad + " "
    if isinstance(obj, dict) and obj:
        yield "{\n"
        for k, (key, v) in enumerate(obj.items()):
            yield f",\n{inner}" if k else inner
            yield f"{json.dumps(str(key))}: "
            yield from json_chunks(v, inner, rows_per_chunk)
        yield f"\n{pad}}}"
    elif isinstance(obj, list) and not _flat(obj):
        yield f"[\n{inner}"
        if all(isinstance(x, list) and all(_number(y) for y in x) for x in obj):
            # rows of numbers hold no string, so "], [" only ever separates two of them
            for k in range(0, len(obj), rows_per_chunk):
                text = json.dumps(obj[k:k + rows_per_chunk])[1:-1]
                yield (f",\n{inner}" if k else "") + text.replace("], [", f"],\n{inner}[")
        else:
            for k, v in enumerate(obj):
                if k:
                    yield f",\n{inner}"
                yield from json_chunks(v, inner, rows_per_chunk)
        yield f"\n{pad}]"
    else:
        yield json.dumps(obj)


def copy_atomic(src, dst) -> None:
    """Copy the regular file ``src`` to ``dst`` as :func:`write_atomic` writes it; a link at
    ``src`` is not followed (``OSError``), one at ``dst`` is replaced."""
    src = os.fspath(src)
    try:
        fd = os.open(src, os.O_RDONLY | _NOFOLLOW | _CLOEXEC)
    except OSError as e:
        raise _naming(e, src) from None
    with os.fdopen(fd, "rb") as g:
        if not stat.S_ISREG(os.fstat(g.fileno()).st_mode):
            raise OSError(f"{src} is not a regular file")
        write_atomic(dst, lambda f: shutil.copyfileobj(g, f))


def _create_temporary(dir_fd: int, folder: str, name: str):
    """(descriptor, name) of a new empty file in the folder ``dir_fd`` (``folder``: its path,
    for the messages), never a link's target."""
    for _ in range(100):
        tmp = f".{name[:48]}.{secrets.token_hex(6)}.tmp"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW | _CLOEXEC, 0o666,
                         dir_fd=dir_fd)
        except FileExistsError:
            continue
        except OSError as e:
            raise _naming(e, os.path.join(folder, name), tmp) from None
        return fd, tmp
    raise FileExistsError(f"no free temporary name in {folder}")


def inside(path, folder) -> bool:
    """Whether ``path``, links resolved, lies in ``folder`` (links resolved too)."""
    base = os.path.realpath(folder)
    return os.path.commonpath([os.path.realpath(path), base]) == base


def output_path(folder, name) -> str:
    """``folder``/``name``, for an output whose name is made from what a file holds (a grasp's
    number in results.json): refused unless ``name`` is a plain file name and the path, links
    resolved, lies in ``folder``.

    Raises
    ------
    ValueError
        ``name`` is empty, '.', '..', holds a separator or a NUL, or leads out of ``folder``.
    """
    folder, name = os.fspath(folder), os.fspath(name)
    seps = [s for s in (os.sep, os.altsep, "\0") if s]
    if name in ("", os.curdir, os.pardir) or any(s in name for s in seps):
        raise ValueError(f"{name!r} is not a file's name")
    path = os.path.join(folder, name)
    if not inside(os.path.dirname(path), folder):
        raise ValueError(f"{path} does not lie in {folder}")
    return path


def make_dir(path, base) -> str:
    """Make the folder ``path`` inside ``base`` (``base`` too, if missing), refusing a symbolic
    link or anything else that is not a plain folder on the way from ``base`` down.

    The folders are walked by their descriptors: each is opened without following a link
    (``O_DIRECTORY | O_NOFOLLOW``) and the next made and opened inside it (``dir_fd``), so a
    folder checked is the folder used, whatever is renamed meanwhile; at the end the path
    itself must still lead to the folder walked (no link swapped in on the way).

    Returns
    -------
    str
        ``path``.

    Raises
    ------
    InputError
        A component below ``base`` is a link or not a folder (it names it: move it away), or
        was replaced while the folders were made.
    OSError
        A folder cannot be made.
    """
    path, base = os.fspath(path), os.fspath(base)
    try:
        os.makedirs(base, exist_ok=True)
    except OSError as e:
        raise _naming(e, base) from None
    rel = os.path.relpath(path, base)
    if rel == os.curdir:
        return path
    if rel.startswith(os.pardir):
        raise ValueError(f"{path} is not inside {base}")
    try:
        fd = os.open(base, _DIRECTORY)  # the caller's folder: a link to it is its choice
    except OSError as e:
        raise _naming(e, base) from None
    try:
        at = base
        for part in rel.split(os.sep):
            at = os.path.join(at, part)
            try:
                os.mkdir(part, dir_fd=fd)
            except FileExistsError:
                pass
            except OSError as e:
                raise _naming(e, at, part) from None
            child = _open_folder(part, fd, at)
            os.close(fd)
            fd = child
        _same_folder(path, base, fd)
    finally:
        os.close(fd)
    return path


def _open_folder(name: str, dir_fd: int, at: str) -> int:
    """The descriptor of the folder ``name`` in the folder ``dir_fd`` (``at``: its path, for
    the message), never through a link."""
    try:
        return os.open(name, _DIRECTORY | _NOFOLLOW, dir_fd=dir_fd)
    except OSError as e:
        try:
            st = os.stat(name, dir_fd=dir_fd, follow_symlinks=False)
        except OSError:
            raise _naming(e, at, name) from None
        _refuse_component(at, st)
        raise _naming(e, at, name) from None


def _refuse_component(at: str, st: os.stat_result) -> None:
    if stat.S_ISLNK(st.st_mode):
        raise InputError(at, "is a symbolic link where the output folder was to be; it is "
                             "not followed: move it away")
    if not stat.S_ISDIR(st.st_mode):
        raise InputError(at, "is not a folder; move it away")


def _same_folder(path: str, base: str, fd: int) -> None:
    """InputError unless ``path`` (from ``base`` down) still leads, without a link, to the
    folder of descriptor ``fd``."""
    at = base
    for part in os.path.relpath(path, base).split(os.sep):
        at = os.path.join(at, part)
        try:
            _refuse_component(at, os.lstat(at))
        except OSError:
            raise InputError(at, "was moved while the output folders were made; move it "
                                 "back or use another folder") from None
    walked, now = os.fstat(fd), os.stat(path)
    if (walked.st_dev, walked.st_ino) != (now.st_dev, now.st_ino):
        raise InputError(path, "was replaced while the output folders were made; use another "
                               "folder")


def open_lock(path) -> int:
    """Open (creating it) the lock file ``path`` for reading and writing, never through a
    link: a regular file of one name only. Returns the descriptor.

    Raises
    ------
    InputError
        ``path`` is a symbolic link, not a regular file, has other hard links, or cannot be
        opened.
    """
    path = os.fspath(path)
    flags = os.O_RDWR | os.O_CREAT | _NOFOLLOW | _CLOEXEC | os.O_NONBLOCK
    name = os.path.basename(path)
    try:
        dir_fd = os.open(os.path.dirname(os.path.abspath(path)), _DIRECTORY)
    except OSError as e:
        raise InputError(path, f"cannot create the lock file ({e.strerror})") from None
    try:
        try:
            fd = os.open(name, flags, 0o666, dir_fd=dir_fd)
        except OSError as e:
            with contextlib.suppress(OSError):
                if stat.S_ISLNK(os.stat(name, dir_fd=dir_fd, follow_symlinks=False).st_mode):
                    raise InputError(path, "is a symbolic link; a lock file is never opened "
                                           "through one: move it away") from None
            raise InputError(path, f"cannot create the lock file ({e.strerror})") from None
    finally:
        os.close(dir_fd)
    st = os.fstat(fd)
    problem = ("is not a regular file" if not stat.S_ISREG(st.st_mode) else
               "has other hard links" if st.st_nlink > 1 else None)
    if problem:
        os.close(fd)
        raise InputError(path, f"{problem}; a lock file is never written through it: move it "
                               f"away")
    return fd
