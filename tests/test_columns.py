"""The result columns of a grasp, declared once (``reporting/columns.py``): results.json's
schema, combinations.csv, the summary's verdict counts and the sweep store's columns follow
the one table."""

import json
import os

from wiregrasp_batch.physics.codes import Verdict
from wiregrasp_batch.reporting.columns import (
    COLUMN,
    COMBINATION_COLUMNS,
    TRIAL_COLUMNS,
    combination_schema,
    csv_cells,
    csv_header,
    verdict_counts,
)

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")


def _schema():
    with open(os.path.join(ROOT, "docs", "schema", "results.schema.json")) as f:
        return json.load(f)


def _bare(schema: dict) -> dict:
    return {k: v for k, v in schema.items() if k != "description"}


def test_the_results_schema_of_a_combination_is_the_table():
    """docs/schema/results.schema.json's combination is the table's: every column required,
    each with its type, bounds and description (a column added to the table and not to the
    schema, or the other way, fails here)."""
    assert _schema()["properties"]["combinations"]["items"] == combination_schema()


def test_the_ranking_and_the_best_grasp_hold_the_tables_columns_as_it_types_them():
    """The ranking's entries and ``best`` repeat a grasp's number, indices and trial scores:
    each with the table's type."""
    props = _schema()["properties"]
    ranking = props["ranking"]["oneOf"][1]["items"]["properties"]
    best = props["best"]["oneOf"][1]["properties"]
    for entry in (ranking, best):
        for name in ("grasp", *TRIAL_COLUMNS):
            assert _bare(entry[name]) == _bare(COLUMN[name].json_schema()), name
    assert _bare(best["indices"]) == _bare(COLUMN["indices"].json_schema())
    assert ranking["nominal_verdict"] == {"enum": [v.label for v in Verdict]}


def test_a_csv_row_holds_the_results_entrys_values_under_their_names():
    """Each combinations.csv cell is the results.json value of the column its header names:
    None an empty cell, the indices space-separated, each hook's pose in hook{h}_x_m,
    hook{h}_y_m, hook{h}_yaw_rad; the columns results.json alone holds are left out."""
    row = {c.name: 1000 + k for k, c in enumerate(COMBINATION_COLUMNS)}
    row["indices"] = [3, 14, 15, 92]
    row["hooks"] = [{"x_m": 0.1 * h, "y_m": -0.1 * h, "yaw_rad": h + 0.5} for h in range(4)]
    row["t_fail_s"] = None
    row["trusted"] = False
    cells = dict(zip(csv_header(), csv_cells(row), strict=True))
    assert cells.pop("indices") == "3 14 15 92"
    assert cells.pop("t_fail_s") == ""
    assert cells.pop("trusted") is False
    for h in range(4):
        assert [cells.pop(f"hook{h}_{f}") for f in ("x_m", "y_m", "yaw_rad")] == [
            0.1 * h, -0.1 * h, h + 0.5]
    assert cells == {c.name: row[c.name] for c in COMBINATION_COLUMNS
                     if c.csv and c.name not in ("indices", "t_fail_s", "trusted", "hooks")}
    json_only = {c.name for c in COMBINATION_COLUMNS if not c.csv}
    assert json_only == {"marginal_reason", "max_spin_deg_s", "t_pickup_s", "fail_spin_deg_s",
                         "fail_drop_mm_s"}


def test_the_summary_counts_every_verdict():
    """A summary counts each verdict under ``n_<label>`` (a part with no grasp lifted: all
    0), and results.json's schema requires every count."""
    counts = {v.label: 10 + v for v in Verdict}
    assert verdict_counts(counts) == {f"n_{v.label}": 10 + v for v in Verdict}
    assert verdict_counts(None) == {f"n_{v.label}": 0 for v in Verdict}
    assert list(verdict_counts(None)) == ["n_fall", "n_tilt", "n_unstable", "n_success"]
    summary = _schema()["properties"]["summary"]
    assert set(verdict_counts(None)) <= set(summary["required"])


def test_the_stores_combination_columns_are_the_tables():
    """Every column of the sweep store's ``combinations`` (bar its keys and the hooks' poses)
    is one of the table's, the trial scores with the table's SQLite type."""
    from wiregrasp_batch.sweep import store

    keys = {"part_sha256", "params_hash", "idx"}
    stored = [c for c in store.COMBINATION_COLUMNS
              if c not in keys and c not in store.HOOK_COLUMNS]
    assert stored and set(stored) <= set(COLUMN), set(stored) - set(COLUMN)
    assert store.HOOK_COLUMNS == tuple(h for h in csv_header() if h.startswith("hook"))
    assert dict(store.TRIAL_COLUMNS) == {name: COLUMN[name].sql for name in TRIAL_COLUMNS}
