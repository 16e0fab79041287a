"""The sweep's SQLite store: one transaction per part, so a kill never leaves half a part.

Tables
------
parts
    One row per (content sha256, params_hash): status 'done' | 'error', counts, timing. A body
    of a file of several bodies has its own row, keyed by its own mesh hash, with ``body``
    naming it ('body_K'; NULL for a whole file); ``no_grasp_reason`` says why a done part has
    no combination; ``best_grasp``, ``best_p_lower`` and ``robust`` name the grasp to send.
part_paths
    Every path seen with that content (duplicates are computed once).
combinations
    One row per validated combination of a done part: verdict, failure time, when the verdict
    was decided (``t_decided_s``: the failure, the early success, or the lift's end), max tilt
    and slip, the four hook poses, its trials' scores (NULL where it was not ranked) and its
    number (``grasp``, the plan's quadruple index; ``idx`` is its row among the part's).

Opening checks the file before a sweep computes anything: a damaged or foreign file, or one
written by a newer version (``PRAGMA user_version`` above ``SCHEMA_VERSION``, or columns this
version does not know), is refused with one line; an older layout that lacks nullable columns
gets them added. Text is stored as UTF-8: a file name that is not (bytes of another encoding)
is stored with those bytes as ``\\xNN`` escapes.
"""

from __future__ import annotations

import json
import logging
import os
import sqlite3

from wiregrasp_batch.errors import InputError

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
"""``PRAGMA user_version`` of this layout (0: a file of the same layout made before it was
versioned, adopted on open)."""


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

# Each combination's trial scores (reporting.results.TRIAL_COLUMNS; rank 1 = the part's best),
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
# and whether it reached the robust level (NULL: not ranked).
PART_COLUMNS = ("sha256", "params_hash", "path", "status", "error", "n_candidates",
                "n_combinations", "n_success", "n_fall", "n_tilt", "n_unstable", "success_rate",
                "backend", "device", "wall_s", "started_at", "finished_at", "out_dir",
                "summary_json", "body", "no_grasp_reason", "best_grasp", "best_p_lower",
                "robust")


def now() -> str:
    """Local time, ISO 8601 to the millisecond."""
    import datetime

    return datetime.datetime.now().astimezone().isoformat(timespec="milliseconds")


def as_text(value):
    """``value`` as storable UTF-8 text: a str from a non-UTF-8 file name (surrogate escapes)
    gets its bytes as ``\\xNN``; anything else is returned unchanged."""
    if not isinstance(value, str):
        return value
    try:
        raw = value.encode("utf-8", "surrogateescape")
    except UnicodeEncodeError:  # a lone surrogate that no file name decodes to
        raw = value.encode("utf-8", "backslashreplace")
    return raw.decode("utf-8", "backslashreplace")


class Store:
    """Open the store at ``path``, creating it if ``create`` (else it must exist).

    Raises
    ------
    InputError
        The file is not a database, is damaged, or has a layout this version cannot use.
    """

    def __init__(self, path: str, create: bool = True):
        self.path = path
        if not create and not os.path.isfile(path):
            raise InputError(path, "no such results database")
        self.conn = sqlite3.connect(path, timeout=60.0, isolation_level=None)
        try:
            self._check_and_migrate()
        except sqlite3.DatabaseError as e:
            self.conn.close()
            what = ("the database is damaged" if "malformed" in str(e) or "corrupt" in str(e)
                    else "not a usable results database")
            raise InputError(path, f"{what} ({e}); move it away or use another folder") from None
        except BaseException:
            self.conn.close()
            raise

    def _check_and_migrate(self) -> None:
        c = self.conn
        check = [r[0] for r in c.execute("PRAGMA quick_check")]
        if check != ["ok"]:
            raise InputError(self.path, f"the database is damaged ({check[0]}); move it away "
                                        f"or use another folder")
        version = c.execute("PRAGMA user_version").fetchone()[0]
        if version > SCHEMA_VERSION:
            raise InputError(self.path, f"written by a newer wiregrasp_batch (layout {version}, "
                                        f"this one reads {SCHEMA_VERSION})")
        c.execute("PRAGMA journal_mode=WAL")
        c.execute("PRAGMA synchronous=NORMAL")
        added = _missing_columns(c, self.path)
        c.execute("BEGIN IMMEDIATE")
        try:
            for table, name, decl in added:
                c.execute(f'ALTER TABLE {table} ADD COLUMN "{name}" {decl}')
            for statement in SCHEMA.split(";"):  # the tables a new file lacks
                if statement.strip():
                    c.execute(statement)
            c.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
            c.execute("COMMIT")
        except BaseException:
            c.execute("ROLLBACK")
            raise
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
        self.conn.execute("INSERT OR IGNORE INTO part_paths VALUES (?, ?)",
                          (sha256, as_text(path)))

    def write_part(self, row: dict, combinations=()) -> None:
        """Write one part (and its combinations) in one transaction, replacing an old row."""
        values = tuple(as_text(row.get(c)) for c in PART_COLUMNS)
        key = (row["sha256"], row["params_hash"])
        c = self.conn
        c.execute("BEGIN IMMEDIATE")
        try:
            c.execute("DELETE FROM combinations WHERE part_sha256=? AND params_hash=?", key)
            c.execute("DELETE FROM parts WHERE sha256=? AND params_hash=?", key)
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
            c.execute("COMMIT")
        except BaseException:
            c.execute("ROLLBACK")
            raise

    def parts(self, params_hash: str | None = None) -> list:
        q = f"SELECT {', '.join(PART_COLUMNS)} FROM parts"
        args = ()
        if params_hash:
            q += " WHERE params_hash=?"
            args = (params_hash,)
        return [dict(zip(PART_COLUMNS, r, strict=True))
                for r in self.conn.execute(q + " ORDER BY path", args)]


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
