"""The sweep's SQLite store: one transaction per part, so a kill never leaves half a part.

Tables
------
parts
    One row per (content sha256, params_hash): status 'done' | 'error', counts, timing. A body
    of a file of several bodies has its own row, keyed by its own mesh hash, with ``body``
    naming it ('body_K'; NULL for a whole file); ``no_grasp_reason`` says why a done part has
    no combination; ``best_grasp``, ``best_p_lower`` and ``robust`` name the grasp to send;
    ``units``, ``orientation`` and ``size_x_mm`` .. ``size_z_mm`` say how the part was read
    and laid on the bed, and how large it is there; ``bed`` what it rested in (powder or a
    plate).
part_paths
    Every path seen with that content (duplicates are computed once).
combinations
    One row per validated combination of a done part: verdict, failure time, when the verdict
    was decided (``t_decided_s``: the failure, the early success, or the lift's end), max tilt
    and slip, the four hook poses, its trials' scores (NULL where it was not ranked) and its
    number (``grasp``, the plan's quadruple index; ``idx`` is its row among the part's).

Opening checks the file before a sweep computes anything. Only the store's own databases are
opened: its ``PRAGMA application_id`` (:data:`APPLICATION_ID`) and nothing in its schema but the
tables it makes (and their keys' indexes), or an empty file (or an empty database), which is
made a store. Anything else, another program's database (views, triggers or indexes of its own
count too), a damaged file or one written by a newer version (``PRAGMA user_version`` above
``SCHEMA_VERSION``, or columns this version does not know), is refused with one line, after
being read as an immutable file (``mode=ro&immutable=1``: no lock, no journal, no byte written,
no file made beside it); an older layout that lacks nullable columns gets them added. A link,
symbolic or hard, at the database or its journal files is never followed nor written through
(SQLite itself opens its journals without following links). The store keeps a rollback
journal (``journal_mode=DELETE``, ``synchronous=FULL``): each part is in the database file
once its transaction commits, so a kill at any moment loses at most the part in flight, and no
write-ahead log is left to lose (about 44 ms a stored part of 256 combinations on a 2-core
machine's disk, against 7 ms in WAL mode, 24 ms with a checkpoint after each part). A write
that fails (a full disk) rolls its transaction back and raises
:class:`~wiregrasp_batch.errors.OutputError` with SQLite's own words, keeping every part stored
before. Text is stored as UTF-8: a file name that is not (bytes of another encoding) is stored
with those bytes as ``\\xNN`` escapes.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import logging
import os
import shutil
import sqlite3
import stat
import tempfile
import urllib.parse

from wiregrasp_batch.errors import InputError, OutputError
from wiregrasp_batch.files import as_text

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
"""``PRAGMA user_version`` of this layout (0: a file of the same layout made before it was
versioned, adopted on open)."""

APPLICATION_ID = int.from_bytes(b"WGrB", "big")
"""``PRAGMA application_id`` of a store: a database without it is opened only if it is
empty."""

_TABLES = frozenset({"parts", "part_paths", "combinations"})
"""The tables of a store; with the indexes of their primary keys (``sqlite_autoindex_*``)
everything its schema holds."""

JOURNALS = ("-wal", "-shm", "-journal")
"""The files SQLite keeps beside a database."""


SCHEMA = """
CREATE TABLE IF NOT EXISTS parts (
  sha256 TEXT NOT NULL,
  params_hash TEXT NOT NULL,
  path TEXT NOT NULL,
  status TEXT NOT NULL CHECK (status IN ('done', 'error')),
  error TEXT,
  n_candidates INTEGER,
  n_combinations INTEGER,
  n_success INTEGER,
  n_fall INTEGER,
  n_tilt INTEGER,
  n_unstable INTEGER,
  success_rate REAL,
  backend TEXT,
  device TEXT,
  wall_s REAL,
  started_at TEXT,
  finished_at TEXT,
  out_dir TEXT,
  summary_json TEXT,
  body TEXT,
  no_grasp_reason TEXT,
  best_grasp INTEGER,
  best_p_lower REAL,
  robust INTEGER,
  units TEXT,
  orientation TEXT,
  size_x_mm REAL,
  size_y_mm REAL,
  size_z_mm REAL,
  bed TEXT,
  PRIMARY KEY (sha256, params_hash)
);
CREATE TABLE IF NOT EXISTS part_paths (
  sha256 TEXT NOT NULL,
  path TEXT NOT NULL,
  PRIMARY KEY (sha256, path)
);
CREATE TABLE IF NOT EXISTS combinations (
  part_sha256 TEXT NOT NULL,
  params_hash TEXT NOT NULL,
  idx INTEGER NOT NULL,
  indices TEXT,
  verdict TEXT NOT NULL,
  t_fail_s REAL,
  t_decided_s REAL,
  max_tilt_deg REAL,
  max_slip_mm REAL,
  max_penetration_mm REAL,
  trusted INTEGER,
""" + ",\n".join(f"  hook{h}_{c} REAL" for h in range(4) for c in ("x_m", "y_m", "yaw_rad")) + """,
  trials INTEGER,
  successes INTEGER,
  success_probability REAL,
  p_lower REAL,
  p_upper REAL,
  rank INTEGER,
  worst_trial_tilt_deg REAL,
  worst_trial_slip_mm REAL,
  grasp INTEGER,
  PRIMARY KEY (part_sha256, params_hash, idx)
);
"""

# Each combination's trial scores (reporting.combinations.TRIAL_COLUMNS; rank 1 = the part's best),
# then its number (``grasp``: the plan's quadruple index, the one a user quotes), the last
# columns of ``combinations``: added to a store made before they existed.
TRIAL_COLUMNS = (("trials", "INTEGER"), ("successes", "INTEGER"),
                 ("success_probability", "REAL"), ("p_lower", "REAL"), ("p_upper", "REAL"),
                 ("rank", "INTEGER"), ("worst_trial_tilt_deg", "REAL"),
                 ("worst_trial_slip_mm", "REAL"))
HOOK_COLUMNS = tuple(f"hook{h}_{c}" for h in range(4) for c in ("x_m", "y_m", "yaw_rad"))
COMBINATION_COLUMNS = (("part_sha256", "params_hash", "idx", "indices", "verdict", "t_fail_s",
                        "t_decided_s", "max_tilt_deg", "max_slip_mm", "max_penetration_mm",
                        "trusted") + HOOK_COLUMNS + tuple(name for name, _ in TRIAL_COLUMNS)
                       + ("grasp",))

# ``best_grasp``, ``best_p_lower``, ``robust``: the grasp to send (NULL: none), its lower bound
# and whether it reached the robust level (NULL: not ranked); ``units``, ``orientation`` and
# ``size_*_mm``: how the part was read and laid, and its extents on the bed; ``bed``: what it
# rested in (NULL: an error).
PART_COLUMNS = ("sha256", "params_hash", "path", "status", "error", "n_candidates",
                "n_combinations", "n_success", "n_fall", "n_tilt", "n_unstable", "success_rate",
                "backend", "device", "wall_s", "started_at", "finished_at", "out_dir",
                "summary_json", "body", "no_grasp_reason", "best_grasp", "best_p_lower",
                "robust", "units", "orientation", "size_x_mm", "size_y_mm", "size_z_mm", "bed")


def now() -> str:
    """Local time, ISO 8601 to the millisecond."""
    return datetime.datetime.now().astimezone().isoformat(timespec="milliseconds")


class Store:
    """Open the store at ``path``, creating it if ``create`` (else it must exist).

    Only a database the store recognises is opened: one with its ``PRAGMA application_id``
    (:data:`APPLICATION_ID`), or an older one of its own without it (its tables and nothing
    else); a new path or an empty file is initialised. Anything else (another program's
    database, a file that is no database) is refused before a byte of it is written, and a
    symbolic link at the path or at its journal files is never followed. ``readonly``: open it
    for reading only (an older layout is read as it is).

    Raises
    ------
    InputError
        A link, not a database, a foreign or damaged database, or a layout this version cannot
        use.
    OutputError
        The database cannot be written (a full disk, a read-only folder): it is left as it was.
    """

    def __init__(self, path: str, create: bool = True, readonly: bool = False):
        self.path = path
        checked = _refuse_links(path)
        if checked is None and (not create or readonly):
            raise InputError(path, "no such results database")
        if checked is not None and checked.st_size > 0:
            _recognise(path)
        try:
            self.conn = self._connect(readonly)
            self.columns = _columns(self.conn)
        except sqlite3.Error as e:
            raise _open_error(path, e, readonly) from None
        try:
            # opened by SQLite through their names: the same files, still of one name each
            opened = _refuse_links(path)
            if opened is None or (checked is not None and (opened.st_dev, opened.st_ino)
                                  != (checked.st_dev, checked.st_ino)):
                raise InputError(path, "was replaced while it was opened; move it away")
        except BaseException:
            self.conn.close()
            raise
        if not _TABLES <= set(self.columns):  # read-only: an empty file or database
            self.conn.close()
            raise InputError(path, "holds no results yet (run a sweep into this folder)")

    def _connect(self, readonly: bool):
        """The checked (and, unless ``readonly``, migrated) connection. Read-only, a folder
        that cannot be written (no room for SQLite's shared-memory file) is read as an
        immutable file where no write-ahead log is pending."""
        try:
            return self._open("?mode=ro" if readonly else "", readonly)
        except sqlite3.OperationalError:
            if not readonly or os.path.exists(self.path + "-wal"):
                raise
            return self._open("?mode=ro&immutable=1", readonly)

    def _open(self, query: str, readonly: bool):
        conn = sqlite3.connect(_uri(self.path, query), uri=True, timeout=60.0,
                               isolation_level=None)
        try:
            self._check(conn)
            if not readonly:
                self._migrate(conn)
        except BaseException:
            conn.close()
            raise
        return conn

    def _check(self, c) -> None:
        check = [r[0] for r in c.execute("PRAGMA quick_check")]
        if check != ["ok"]:
            raise InputError(self.path, f"the database is damaged ({check[0]}); move it away "
                                        f"or use another folder")
        _judge(self.path, *_identity_of(c))  # as read with its log, if one was pending

    def _migrate(self, c) -> None:
        """Add what an older layout or a new file lacks (nothing is written if nothing
        lacks)."""
        version = c.execute("PRAGMA user_version").fetchone()[0]
        added = _missing_columns(c, self.path)
        tables = set(_columns(c))
        app = c.execute("PRAGMA application_id").fetchone()[0]
        if c.execute("PRAGMA journal_mode").fetchone()[0].lower() != "delete":
            c.execute("PRAGMA journal_mode=DELETE")  # a store of a WAL layout: its log merged
        c.execute("PRAGMA synchronous=FULL")
        if not added and tables >= _TABLES and app == APPLICATION_ID \
                and version == SCHEMA_VERSION:
            return  # nothing to change: nothing written
        with _transaction(c, self.path):
            for table, name, decl in added:
                c.execute(f'ALTER TABLE {table} ADD COLUMN "{name}" {decl}')
            for statement in SCHEMA.split(";"):  # the tables a new file lacks
                if statement.strip():
                    c.execute(statement)
            c.execute(f"PRAGMA application_id={APPLICATION_ID}")
            c.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
        if added:
            log.warning("%s: older layout, added the columns %s", self.path,
                        ", ".join(f"{t}.{n}" for t, n, _ in added))

    def close(self) -> None:
        self.conn.close()

    def status(self, sha256: str, params_hash: str):
        row = self.conn.execute("SELECT status FROM parts WHERE sha256=? AND params_hash=?",
                                (sha256, params_hash)).fetchone()
        return None if row is None else row[0]

    def add_path(self, sha256: str, path: str) -> None:
        with _transaction(self.conn, self.path):
            self.conn.execute("INSERT OR IGNORE INTO part_paths VALUES (?, ?)",
                              (sha256, as_text(path)))

    def forget_path(self, sha256: str, path: str) -> None:
        """Drop the record that ``path`` had content ``sha256`` (the file changed)."""
        with _transaction(self.conn, self.path):
            self.conn.execute("DELETE FROM part_paths WHERE sha256=? AND path=?",
                              (sha256, as_text(path)))

    def write_part(self, row: dict, combinations=(), replaces=()) -> None:
        """Write one part (and its combinations) in one transaction, replacing an old row and
        the rows of the keys ``replaces`` ((sha256, params_hash) pairs).

        Raises
        ------
        OutputError
            The database could not be written (a full disk): nothing of the part is stored,
            the parts stored before are kept.
        """
        values = tuple(as_text(row.get(c)) for c in PART_COLUMNS)
        key = (row["sha256"], row["params_hash"])
        c = self.conn
        with _transaction(c, self.path):
            for k in (key, *replaces):
                c.execute("DELETE FROM combinations WHERE part_sha256=? AND params_hash=?", k)
                c.execute("DELETE FROM parts WHERE sha256=? AND params_hash=?", k)
            c.execute(f"INSERT INTO parts ({', '.join(PART_COLUMNS)}) VALUES "
                      f"({', '.join('?' * len(PART_COLUMNS))})", values)
            c.executemany(
                f"INSERT INTO combinations ({', '.join(COMBINATION_COLUMNS)}) VALUES "
                f"({', '.join('?' * len(COMBINATION_COLUMNS))})",
                [(row["sha256"], row["params_hash"], k,
                  None if r["indices"] is None else json.dumps(r["indices"]), r["verdict"],
                  r["t_fail_s"], r.get("t_decided_s"), r["max_tilt_deg"], r["max_slip_mm"],
                  r["max_penetration_mm"], int(r["trusted"]))
                 + tuple(r["hooks"][h][k2] for h in range(4) for k2 in ("x_m", "y_m", "yaw_rad"))
                 + tuple(r.get(name) for name, _ in TRIAL_COLUMNS) + (r.get("grasp"),)
                 for k, r in enumerate(combinations)])

    def parts(self, params_hash: str | None = None) -> list:
        """Every part row (of ``params_hash`` if given), ordered by path; a column an older
        layout opened read-only lacks reads None."""
        have = [c for c in PART_COLUMNS if c in self.columns.get("parts", ())]
        q = f"SELECT {', '.join(have)} FROM parts"
        args = ()
        if params_hash:
            q += " WHERE params_hash=?"
            args = (params_hash,)
        return [{**dict.fromkeys(PART_COLUMNS), **dict(zip(have, r, strict=True))}
                for r in self.conn.execute(q + " ORDER BY path", args)]


@contextlib.contextmanager
def _transaction(conn, path: str):
    """One write transaction; whatever fails rolls it back, and an error of SQLite's (a full
    disk) becomes an :class:`OutputError` naming the file. SQLite may have rolled back itself
    already (it does on a full disk): then there is nothing to roll back, and the error stays
    the original one."""
    try:
        conn.execute("BEGIN IMMEDIATE")
        yield
        conn.execute("COMMIT")
    except BaseException as e:
        if conn.in_transaction:
            with contextlib.suppress(sqlite3.Error):
                conn.execute("ROLLBACK")
        if isinstance(e, sqlite3.Error):
            raise OutputError(path, f"cannot write ({e}); what was stored before is kept"
                              ) from None
        raise


def _refuse_links(path: str):
    """InputError if the database or one of its journal files is a symbolic link, has other
    hard links (the data of a file elsewhere, another sweep's store), or is not a regular
    file. Each is looked at from its folder's descriptor, never through a link. Returns the
    database's ``os.stat_result`` (None: there is none)."""
    folder = os.path.dirname(os.path.abspath(path))
    name = os.path.basename(path)
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        raise OutputError(folder, f"cannot open the folder ({e.strerror})") from None
    try:
        found = None
        for suffix in ("", *JOURNALS):
            try:
                st = os.stat(name + suffix, dir_fd=fd, follow_symlinks=False)
            except FileNotFoundError:
                continue
            where = path + suffix
            if stat.S_ISLNK(st.st_mode):
                raise InputError(where, "is a symbolic link; the results database is never "
                                        "opened through one: move it away")
            if not stat.S_ISREG(st.st_mode):
                raise InputError(where, "is not a regular file; move it away")
            if st.st_nlink > 1:
                raise InputError(where, "has other hard links; the results database is never "
                                        "written through one: move it away")
            if not suffix:
                found = st
        return found
    finally:
        os.close(fd)


def _uri(path: str, query: str = "") -> str:
    """An SQLite file URI of ``path`` (any bytes in the name)."""
    return "file:" + urllib.parse.quote(os.fsencode(os.path.abspath(path))) + query


def _identity_of(conn):
    """(application_id, user_version, [(type, name, table) of every schema entry]) of the
    database of ``conn``."""
    app = conn.execute("PRAGMA application_id").fetchone()[0]
    version = conn.execute("PRAGMA user_version").fetchone()[0]
    entries = conn.execute("SELECT type, name, tbl_name FROM sqlite_master").fetchall()
    return app, version, entries


def _identity(path: str):
    """:func:`_identity_of` the database file, read without a byte or a file written beside
    it: as an immutable file (no lock, no journal, no shared-memory file). Where a journal is
    pending beside it (a rollback journal of a write killed halfway, or a write-ahead log,
    which may hold the header and schema alone), the file and that journal are read from a
    private copy in the system's temporary folder, as SQLite would read them."""
    pending = [j for j in ("-journal", "-wal") if os.path.exists(path + j)
               and os.path.getsize(path + j) > 0]
    if not pending:
        conn = sqlite3.connect(_uri(path, "?mode=ro&immutable=1"), uri=True)
        try:
            return _identity_of(conn)
        finally:
            conn.close()
    with tempfile.TemporaryDirectory(prefix="wiregrasp-store-") as tmp:
        copy = os.path.join(tmp, "results.sqlite")
        for suffix in ("", *pending):
            shutil.copyfile(path + suffix, copy + suffix)
        conn = sqlite3.connect(_uri(copy))
        try:
            return _identity_of(conn)
        finally:
            conn.close()


def _ours(entry) -> bool:
    """Whether a schema entry (type, name, table) is one the store makes: its tables and the
    indexes of their primary keys."""
    kind, name, table = entry
    return (kind == "table" and name in _TABLES) or (
        kind == "index" and table in _TABLES and name.startswith(f"sqlite_autoindex_{table}_"))


def _judge(path: str, app: int, version: int, entries) -> None:
    """Refuse a database that is not a store of this package, or an empty one, by its
    identity (:func:`_identity_of`).

    Raises
    ------
    InputError
        Another program's database, one with schema entries the store never made, or a newer
        layout.
    """
    if app == 0 and version == 0 and not entries:
        return  # an empty database: made a store
    if app != APPLICATION_ID:
        kinds = {}
        for kind, name, _ in entries:
            if not name.startswith("sqlite_autoindex_"):  # a table's key: said by its table
                kinds.setdefault(kind, []).append(name)
        plural = {"table": "tables", "view": "views", "trigger": "triggers", "index": "indexes"}
        what = (f"application id {app}" if app else
                "; ".join(f"{plural.get(k, k)} {', '.join(sorted(kinds[k]))}"
                          for k in sorted(kinds, key=lambda k: list(plural).index(k)
                                          if k in plural else len(plural)))
                or f"user_version {version}")
        raise InputError(path, f"a database of another program ({what}), not a results "
                               f"database of wiregrasp_batch; left as it is: use another "
                               f"folder")
    if version > SCHEMA_VERSION:
        raise InputError(path, f"written by a newer wiregrasp_batch (layout {version}, this "
                               f"one reads {SCHEMA_VERSION})")
    foreign = sorted(f"{kind} {name}" for kind, name, table in entries
                     if not _ours((kind, name, table)))
    if foreign:
        raise InputError(path, f"holds entries the store never made ({', '.join(foreign)}): "
                               f"another program's, or changed by one; left as it is: use "
                               f"another folder")


def _recognise(path: str) -> None:
    """Refuse, untouched, a file that is not a store of this package (see :class:`Store`).

    Raises
    ------
    InputError
        Not an SQLite file, another program's database, a newer layout, or a damaged file.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0)
                     | getattr(os, "O_CLOEXEC", 0))
        try:
            head = os.read(fd, 16)
        finally:
            os.close(fd)
    except OSError as e:
        raise InputError(path, f"cannot read it ({e.strerror})") from None
    if head != b"SQLite format 3\0":
        raise InputError(path, "not a results database (not an SQLite file); left as it is: "
                               "move it away or use another folder")
    try:
        identity = _identity(path)
    except sqlite3.Error as e:
        raise _open_error(path, e) from None
    _judge(path, *identity)


def _open_error(path: str, e: sqlite3.Error, readonly: bool = False) -> Exception:
    """The one-line error of a database that SQLite could not open or check."""
    text = str(e)
    if any(w in text for w in ("malformed", "corrupt", "not a database")):
        return InputError(path, f"the database is damaged ({text}); move it away or use "
                                f"another folder")
    if isinstance(e, sqlite3.OperationalError):
        return OutputError(path, f"cannot open it{'' if readonly else ' for writing'} "
                                 f"({text})")
    return InputError(path, f"not a usable results database ({text}); move it away or use "
                            f"another folder")


def _columns(conn) -> dict:
    """{table: [column names]} of the store's tables in ``conn``."""
    names = [r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")]
    return {t: [r[1] for r in conn.execute(f'PRAGMA table_info("{t}")')]
            for t in names if t in _TABLES}


def _missing_columns(conn, path: str) -> list:
    """Columns of ``SCHEMA`` that the file's existing tables lack, as (table, name, type).

    Raises
    ------
    InputError
        A table has a column ``SCHEMA`` does not know (a newer version wrote it), or lacks one
        that cannot be added (part of the key, or NOT NULL).
    """
    ref = sqlite3.connect(":memory:")
    ref.executescript(SCHEMA)
    missing = []
    for (table,) in ref.execute("SELECT name FROM sqlite_master WHERE type='table'"):
        have = {r[1] for r in conn.execute(f"PRAGMA table_info({table})")}
        if not have:
            continue  # a new table: created by SCHEMA
        want = {r[1]: r for r in ref.execute(f"PRAGMA table_info({table})")}
        extra = sorted(have - set(want))
        if extra:
            raise InputError(path, f"table {table} has columns this version does not know "
                                   f"({', '.join(extra)}): written by a newer wiregrasp_batch")
        for name in [n for n in want if n not in have]:
            _, _, decl, notnull, _, pk = want[name]
            if notnull or pk:
                raise InputError(path, f"table {table} lacks its column {name}, which cannot "
                                       f"be added: an incompatible layout; move the file away "
                                       f"or use another folder")
            missing.append((table, name, decl))
    ref.close()
    return missing
