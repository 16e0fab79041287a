"""The result columns of a grasp, declared once: results.json's ``combinations`` (its schema,
docs/schema/results.schema.json, is made from them: :func:`combination_schema`), combinations.csv
(:func:`csv_header`, :func:`csv_cells`), and the verdict counts of a summary
(:func:`verdict_counts`). Pure."""

from __future__ import annotations

from dataclasses import dataclass, field

from wiregrasp_batch.physics.codes import Verdict


@dataclass(frozen=True)
class Column:
    """One result column of a grasp.

    Attributes
    ----------
    name : str
        Its key in results.json's combinations (and its combinations.csv header).
    type : str
        The JSON Schema type of its value: 'integer', 'number', 'boolean', 'string', 'array'.
    unit : str
        Its unit ('' for none), as its name ends.
    help : str
        What it holds (its schema's description).
    null : bool
        Whether it may be null (None: where it does not apply).
    csv : bool
        Whether combinations.csv has it (in this table's order).
    schema : dict
        More of its JSON Schema than its type (bounds, an enum, the items of an array).
    group : str
        The columns written together: 'trial' (the ranking's scores, :data:`TRIAL_COLUMNS`),
        'collider' (the convex pieces at the hooks, :data:`COLLIDER_COLUMNS`), '' the rest.
    """

    name: str
    type: str
    unit: str
    help: str
    null: bool = True
    csv: bool = True
    schema: dict = field(default_factory=dict)
    group: str = ""

    @property
    def sql(self) -> str:
        """Its SQLite type in the sweep's store (a boolean as 0/1, an array as text)."""
        return {"integer": "INTEGER", "number": "REAL", "boolean": "INTEGER"}.get(self.type,
                                                                                   "TEXT")

    def json_schema(self) -> dict:
        """The column's JSON Schema, as results.schema.json holds it."""
        if "enum" in self.schema or "oneOf" in self.schema:
            out = dict(self.schema)
        else:
            out = {"type": [self.type, "null"] if self.null else self.type, **self.schema}
        return {**out, "description": self.help}


HOOK_FIELDS = ("x_m", "y_m", "yaw_rad")
"""Each hook's pose in a grasp's ``hooks``: its position in the part frame (m) and its tip's
direction (rad); combinations.csv has them as ``hook{h}_{field}``, h = 0..3."""

_INDICES = {"oneOf": [{"type": "null"}, {"type": "array", "items": {"type": "integer"},
                                         "minItems": 4, "maxItems": 4}]}
_HOOKS = {"items": {"type": "object", "required": list(HOOK_FIELDS),
                    "properties": {f: {"type": "number"} for f in HOOK_FIELDS}},
          "minItems": 4, "maxItems": 4}

COMBINATION_COLUMNS = (
    Column("grasp", "integer", "", "The grasp's number: its quadruple index in plan.json "
           "(validate: its index in the grasps file).", null=False, schema={"minimum": 0}),
    Column("indices", "array", "", "The plan's candidate points of its four hooks (null: "
           "given hooks); combinations.csv: space-separated.", schema=_INDICES),
    Column("verdict", "string", "", "Its verdict: " + ", ".join(v.label for v in Verdict) + ".",
           null=False, schema={"enum": [v.label for v in Verdict]}),
    Column("t_fail_s", "number", "s", "When it failed (null: a success)."),
    Column("t_decided_s", "number", "s", "When its verdict was decided: its failure, its proof "
           "of steadiness (early success), or the lift's end."),
    Column("max_tilt_deg", "number", "deg", "The part's largest total rotation since "
           "settling, up to the decision, degrees."),
    Column("max_lean_deg", "number", "deg", "The largest lean of the part's rotation (its tip "
           "off the vertical) since settling, up to the decision, degrees."),
    Column("max_yaw_deg", "number", "deg", "The largest yaw of the part's rotation (its turn "
           "about the vertical) since settling, up to the decision, degrees."),
    Column("max_slip_mm", "number", "mm", "The part's largest drop relative to the mean wire "
           "height since the pick-up, up to the decision, mm (0 if never picked up)."),
    Column("max_penetration_mm", "number", "mm", "The deepest part-wire penetration up to the "
           "decision, mm (deeper than the wire is thick: untrusted, unstable)."),
    Column("trusted", "boolean", "", "False where the simulation cannot be trusted (a buffer "
           "overflow, or the part sunk into a wire deeper than it is thick): unstable.",
           null=False),
    Column("marginal", "boolean", "", "A verdict a small change of the model could flip "
           "(physics/marginal.py): a success near the tilt or fall threshold, a tilt or fall "
           "that crossed its threshold slowly.", null=False),
    Column("picked_up", "boolean", "", "Whether the tips carried the part (the hooks at least "
           "pickup_share of its resting load, the bed no more than the rest, for "
           "pickup_hold_s) before the decision.", null=False),
    Column("pickup_height_mm", "number", "mm", "How far the wires closed in on the part before "
           "they carried it, mm: the tip gap, plus the underside's height above the tips' start "
           "where it is curved or chamfered (null: never picked up)."),
    Column("start_inside_mm", "number", "mm", "How deep a wire or tip of this grasp starts "
           "inside the convex pieces, mm: 0 for a lifted grasp (one that starts inside is not "
           "lifted, see not_lifted); null: not checked.", schema={"minimum": 0}, group="collider"),
    Column("collider_bulge_mm", "number", "mm", "The largest distance the convex pieces reach "
           "past the part's true surface within 1 mm of this grasp's wires and tips, mm (the "
           "worst of its four hooks); null: not checked or not measured.", group="collider"),
    Column("hooks", "array", "", "Its four hooks, each its position in the part frame (x_m, "
           "y_m, m) and its tip's direction (yaw_rad); combinations.csv: hook{h}_x_m, "
           "hook{h}_y_m, hook{h}_yaw_rad.", null=False, schema=_HOOKS),
    Column("trials", "integer", "", "The race's trials of it (null: not ranked).", group="trial"),
    Column("successes", "integer", "", "Its successful trials (null: not ranked).", group="trial"),
    Column("success_probability", "number", "", "Its trials' share of successes (null: not "
           "ranked).", group="trial"),
    Column("p_lower", "number", "", "The 95 % interval's lower bound of its success "
           "probability (null: not ranked).", group="trial"),
    Column("p_upper", "number", "", "The 95 % interval's upper bound of its success "
           "probability (null: not ranked).", group="trial"),
    Column("rank", "integer", "", "Its rank among the ranked grasps, 1 = best (null: not "
           "ranked).", group="trial"),
    Column("worst_trial_tilt_deg", "number", "deg", "The largest tilt of its successful trials, "
           "degrees (null: not ranked or none succeeded).", group="trial"),
    Column("worst_trial_slip_mm", "number", "mm", "The largest drop of its successful trials, "
           "mm (null: not ranked or none succeeded).", group="trial"),
    Column("marginal_reason", "string", "", "Why the verdict is marginal (null where it is "
           "not).", csv=False),
    Column("max_spin_deg_s", "number", "deg/s", "The part's largest angular speed since the "
           "pick-up, up to the decision, degrees/s: a part caught after tipping spun fast.",
           csv=False),
    Column("t_pickup_s", "number", "s", "When the part was picked up, s (null: never).",
           csv=False),
    Column("fail_spin_deg_s", "number", "deg/s", "The part's angular speed at its failure, "
           "degrees/s (null: a success or unstable).", csv=False),
    Column("fail_drop_mm_s", "number", "mm/s", "The part's speed downwards relative to the wires "
           "at its failure, mm/s (null: a success or unstable).", csv=False),
)
"""Every column of a grasp's results, combinations.csv's in its order."""

COLUMN = {c.name: c for c in COMBINATION_COLUMNS}
"""The columns by name."""

TRIAL_COLUMNS = tuple(c.name for c in COMBINATION_COLUMNS if c.group == "trial")
"""A grasp's trial scores (None where it was not ranked), in results.json's combinations and
ranking, combinations.csv and the sweep's store."""

COLLIDER_COLUMNS = tuple(c.name for c in COMBINATION_COLUMNS if c.group == "collider")
"""A grasp's collider figures, the worst of its four hooks (``reporting.colliders``)."""


def combination_schema() -> dict:
    """The JSON Schema of one of results.json's ``combinations``."""
    return {"type": "object", "required": [c.name for c in COMBINATION_COLUMNS],
            "properties": {c.name: c.json_schema() for c in COMBINATION_COLUMNS}}


def csv_header() -> list:
    """combinations.csv's header."""
    out = []
    for c in COMBINATION_COLUMNS:
        if c.name == "hooks":
            out += [f"hook{h}_{f}" for h in range(4) for f in HOOK_FIELDS]
        elif c.csv:
            out.append(c.name)
    return out


def csv_cells(row: dict) -> list:
    """A grasp's combinations.csv row from its results.json entry ``row``: None as an empty
    cell, the indices space-separated, each hook's pose in its own cells."""
    out = []
    for c in COMBINATION_COLUMNS:
        value = row[c.name]
        if c.name == "hooks":
            out += [value[h][f] for h in range(4) for f in HOOK_FIELDS]
        elif not c.csv:
            continue
        elif value is None:
            out.append("")
        elif c.name == "indices":
            out.append(" ".join(map(str, value)))
        else:
            out.append(value)
    return out


SUMMARY_ORDER = (*(v for v in Verdict if v != Verdict.SUCCESS), Verdict.SUCCESS)
"""The verdicts in a summary's order, the paper's Table III's: each failure, then the
successes."""


def verdict_counts(counts: dict) -> dict:
    """A summary's counts of each verdict, ``n_<label>`` (``counts``: label -> number, as
    ``verdicts.count_verdicts`` gives them; None: a part with no grasp lifted, all 0), in
    :data:`SUMMARY_ORDER`."""
    return {f"n_{v.label}": 0 if counts is None else int(counts[v.label])
            for v in SUMMARY_ORDER}
