"""The sweep's SQLite store: one transaction per part, so a kill never leaves half a part.

Tables
------
parts
    One row per (content sha256, params_hash): status 'done' | 'error', counts, timing. A body
    of a file of several bodies has its own row, keyed by its own mesh hash, with ``body``
    naming it ('body_K'; NULL for a whole file); ``no_grasp_reason`` says why a done part has
    no combination.
part_paths
    Every path seen with that content (duplicates are computed once).
combinations
    One row per validated combination of a done part: verdict, failure time, when the verdict
    was decided (``t_decided_s``: the failure, the early success, or the lift's end), max tilt
    and slip, the four hook poses, and its trials' scores (NULL where it was not ranked). A
    store made before ``t_decided_s`` or the trial scores existed gains their columns when
    opened.
"""

from __future__ import annotations

import json
import sqlite3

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
  PRIMARY KEY (part_sha256, params_hash, idx)
);
"""

# Each combination's trial scores (reporting.results.TRIAL_COLUMNS; rank 1 = the part's best),
# the last columns of ``combinations``: added to a store made before they existed.
TRIAL_COLUMNS = (("trials", "INTEGER"), ("successes", "INTEGER"),
                 ("success_probability", "REAL"), ("p_lower", "REAL"), ("p_upper", "REAL"),
                 ("rank", "INTEGER"))
HOOK_COLUMNS = tuple(f"hook{h}_{c}" for h in range(4) for c in ("x_m", "y_m", "yaw_rad"))
COMBINATION_COLUMNS = (("part_sha256", "params_hash", "idx", "indices", "verdict", "t_fail_s",
                        "t_decided_s", "max_tilt_deg", "max_slip_mm", "max_penetration_mm",
                        "trusted") + HOOK_COLUMNS + tuple(name for name, _ in TRIAL_COLUMNS))
PART_COLUMNS = ("sha256", "params_hash", "path", "status", "error", "n_candidates",
                "n_combinations", "n_success", "n_fall", "n_tilt", "n_unstable", "success_rate",
                "backend", "device", "wall_s", "started_at", "finished_at", "out_dir",
                "summary_json", "body", "no_grasp_reason")
# Columns added after the first layout, added to an older store when it is opened.
ADDED_COLUMNS = ("body", "no_grasp_reason")


def now() -> str:
    """Local time, ISO 8601 to the millisecond."""
    import datetime

    return datetime.datetime.now().astimezone().isoformat(timespec="milliseconds")


class Store:
    """Open (and create) the store at ``path``."""

    def __init__(self, path: str):
        self.path = path
        self.conn = sqlite3.connect(path, timeout=60.0, isolation_level=None)
        self.conn.execute("PRAGMA journal_mode=WAL")
        self.conn.execute("PRAGMA synchronous=NORMAL")
        self.conn.executescript(SCHEMA)
        have = {r[1] for r in self.conn.execute("PRAGMA table_info(parts)")}
        for col in ADDED_COLUMNS:
            if col not in have:
                self.conn.execute(f"ALTER TABLE parts ADD COLUMN {col} TEXT")
        have = {r[1] for r in self.conn.execute("PRAGMA table_info(combinations)")}
        for name, kind in (("t_decided_s", "REAL"), *TRIAL_COLUMNS):
            if name not in have:  # a store from before the column existed
                self.conn.execute(f"ALTER TABLE combinations ADD COLUMN {name} {kind}")

    def close(self) -> None:
        self.conn.close()

    def status(self, sha256: str, params_hash: str):
        row = self.conn.execute("SELECT status FROM parts WHERE sha256=? AND params_hash=?",
                                (sha256, params_hash)).fetchone()
        return None if row is None else row[0]

    def add_path(self, sha256: str, path: str) -> None:
        self.conn.execute("INSERT OR IGNORE INTO part_paths VALUES (?, ?)", (sha256, path))

    def write_part(self, row: dict, combinations=()) -> None:
        """Write one part (and its combinations) in one transaction, replacing an old row."""
        values = tuple(row.get(c) for c in PART_COLUMNS)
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
                 + tuple(r.get(name) for name, _ in TRIAL_COLUMNS)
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
