"""Frozen parameter dataclasses, one per stage, composed into one :class:`Config`.

Every field carries its unit in its name, and in its metadata (:func:`option`) everything else
about it, declared once: its command-line option, help text, longer description, choices and
range. The CLI is generated from these classes, so a default, a help text and the option an
error message names all come from here; so are the classes' docstrings (their Attributes), and
``__post_init__`` rejects a value outside its choices or range with a
:class:`~wiregrasp_batch.errors.ParamError` naming the option. Why each default is what it is:
docs/performance.md, "Parameter defaults".
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import json
import textwrap
from dataclasses import dataclass, field

from wiregrasp_batch.errors import ParamError

UNITS = ("auto", "mm", "m", "in")
ORIENTATIONS = ("as-is", "flat")
DILATIONS = ("exact", "iterative")
BODIES = ("split", "merged")
BEDS = ("powder", "plate")

TIP_REACH_MM = 3.0
"""How far the default bent tip reaches under the part beyond the offset contour, mm: the
default tip length is the outline offset + this (4.5 mm at the defaults)."""


BACKENDS = ("auto", "cuda", "cpu", "mujoco")


@dataclass(frozen=True)
class Bound:
    """A range bound that follows other fields of the parameters: ``text`` says it (in the
    docstring), ``of(params)`` gives its value."""

    text: str
    of: object

    def __call__(self, params):
        return self.of(params)


def field_bound(name: str) -> Bound:
    """A bound at the value of field ``name`` of the same parameters."""
    return Bound(f"``{name}``", lambda p: getattr(p, name))


def option(default, help: str, *, lo=None, hi=None, doc: str | None = None,
           flag: str | None = None, choices=None, invert: str | None = None,
           validate: bool = True, from_grasps: bool = False):
    """A dataclass field with its command-line option.

    Parameters
    ----------
    default
        The default value (immutable).
    help : str
        Help text (the default is appended by the CLI), the first sentence of its description.
    lo, hi : number or Bound, optional
        The values accepted, inclusive (checked by ``__post_init__``); a field whose default is
        None also takes None (not given).
    doc : str, optional
        What the description says beyond ``help``.
    flag : str, optional
        The option's name; default ``--`` + the field name with dashes.
    choices : tuple, optional
        Allowed values.
    invert : str, optional
        For a bool field that defaults to True: the flag that sets it False (e.g.
        ``--keep-failed`` for ``retire_failed``).
    validate : bool
        Whether ``validate`` (given placements, no planning) offers the option too.
    from_grasps : bool
        ``validate`` takes the value from the grasp file's placement unless the option is
        given (and then refuses a file made otherwise).
    """
    return field(default=default, metadata={"help": help, "lo": lo, "hi": hi, "doc": doc,
                                            "flag": flag, "choices": choices,
                                            "invert": invert, "validate": validate,
                                            "from_grasps": from_grasps})


def flag_of(cls, name: str) -> str:
    """The command-line option of field ``name`` of a parameter dataclass."""
    f = cls.__dataclass_fields__[name]
    md = f.metadata
    return md.get("invert") or md.get("flag") or "--" + name.replace("_", "-")


def _check(obj, name: str, cond: bool, msg: str) -> None:
    if not cond:
        raise ParamError(f"{flag_of(type(obj), name)} {msg}")


def check_range(flag: str, value, lo, hi) -> None:
    """ParamError ``<flag> must be between <lo> and <hi>, got <value>`` unless ``lo <= value <=
    hi`` (None is out of range): the check of every numeric option."""
    if value is None or not lo <= value <= hi:
        raise ParamError(f"{flag} must be between {lo} and {hi}, got {value}")


def _bound(b, params):
    return b(params) if isinstance(b, Bound) else b


class _Checked:
    """The check every parameter dataclass makes as it is built: each field in its choices and
    range (its metadata), then the relations between fields (:meth:`_relations`)."""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            md, value = f.metadata, getattr(self, f.name)
            if md["choices"]:
                _check(self, f.name, value in md["choices"],
                       f"must be one of {', '.join(md['choices'])}")
            elif md["lo"] is not None and not (value is None and f.default is None):
                check_range(flag_of(type(self), f.name), value, _bound(md["lo"], self),
                            _bound(md["hi"], self))
        self._relations()

    def _relations(self) -> None:
        """What a field's range cannot say (ParamError naming the option)."""


def _shown(value) -> str:
    return value.text if isinstance(value, Bound) else repr(value)


def _describe(f) -> str:
    """A field's description: its help and doc as sentences, its option, default and
    range."""
    md = f.metadata
    text = md["help"].replace("%%", "%")
    text = text[0].upper() + text[1:] + "."
    if md["doc"]:
        text += " " + md["doc"]
    flag = md["invert"] or md["flag"] or "--" + f.name.replace("_", "-")
    facts = [f"``{flag}``" if f.type != "bool" else f"``{flag}`` sets it {not f.default}"]
    if md["choices"]:
        facts.append("one of " + ", ".join(repr(c) for c in md["choices"]))
    elif md["lo"] is not None:
        facts.append(f"{_shown(md['lo'])} to {_shown(md['hi'])}")
    facts.append(f"default {f.default!r}")
    return text + " (" + "; ".join(facts) + ")"


def documented(cls):
    """``cls`` (a parameter dataclass) with the Attributes of its docstring made from its
    fields' metadata (:func:`_describe`), after the docstring it has."""
    entries = []
    for f in dataclasses.fields(cls):
        kind = str(f.type).replace(" | None", " or None")
        body = textwrap.fill(_describe(f), 96, initial_indent=" " * 8,
                             subsequent_indent=" " * 8, break_on_hyphens=False)
        entries.append(f"    {f.name} : {kind}\n{body}")
    head = inspect.cleandoc(cls.__doc__ or "")
    cls.__doc__ = (textwrap.indent(head, "    ").lstrip() + "\n\n    Attributes\n    ----------\n"
                   + "\n".join(entries) + "\n")
    return cls


@documented
@dataclass(frozen=True)
class PlanParams(_Checked):
    """Parameters of the planning stage (paper section III.A-F, Table I)."""

    units: str = option("auto", "unit of the STL coordinates (auto: decided from the extents, "
                                "and printed; refused where two units are plausible)",
                        choices=UNITS, from_grasps=True)
    orientation: str = option("as-is", "as printed, or resting flat on its largest stable "
                                       "hull face", choices=ORIENTATIONS, from_grasps=True)
    bitmap_size_px: int = option(2500, "silhouette bitmap width = height, px",
                                 lo=64, hi=20000, flag="--bitmap-size", validate=False)
    pixels_per_mm: float | None = option(None, "bitmap scale, px/mm (default: the part plus "
                                               "offset fills ~80%% of the bitmap)",
                                         lo=0.01, hi=1000, validate=False)
    wire_diameter_mm: float = option(0.8, "gripper wire diameter, mm", lo=0.05, hi=20.0,
                                     doc="The outline's offset and the simulated wires.")
    clearance_mm: float = option(1.1, "gap between wire surface and part, mm; outline offset "
                                      "= wire radius + clearance", lo=0.0, hi=50.0)
    dilation: str = option("exact", "exact Euclidean offset, or the paper's repeated 3x3 "
                                    "dilation", choices=DILATIONS, validate=False,
                           doc="'exact': a distance transform.")
    n_target: int = option(80, "the contour is resampled to n+1 evenly spaced points",
                           lo=7, hi=2000, validate=False)
    convex_angle_deg: float = option(10.0, "turning-angle threshold between flat and "
                                           "concave/convex, degrees", lo=0.0, hi=90.0,
                                     validate=False, doc="The paper's equations 8-9.")
    min_interval: int = option(2, "smallest cyclic index gap between two points of a "
                                  "quadruple", lo=1, validate=False,
                               hi=Bound("(n_target + 1) // 4", lambda p: (p.n_target + 1) // 4))
    distance_factor: float = option(0.03, "largest polygon-centroid distance, as a fraction "
                                          "of the XY bounding-box diagonal", validate=False,
                                    doc="In (0, 1].")
    bodies: str = option("split", "split: every disconnected body of the file is a part of "
                                  "its own, with its own outputs; merged: the whole file is one "
                                  "part", choices=BODIES, validate=False,
                         doc="Each body is planned and validated alone; a file of one body is "
                             "one part either way.")
    fuse_gap_mm: float = option(0.1, "shells whose surfaces cross or come closer than this "
                                     "are one part (they fuse when printed), mm",
                                lo=0.0, hi=10.0, validate=False,
                                doc="With ``bodies`` 'split'.")
    feature_scale_mm: float | None = option(None, "outline features (teeth, notches) narrower "
                                                  "than this are ignored when classifying "
                                                  "points, mm (default: the bent tip's length, "
                                                  "offset + 3 mm; 0: the paper's rule)",
                                            lo=0.0, hi=1000.0, validate=False,
                                            doc="A point convex only because of such a "
                                                "feature is not convex "
                                                "(``contour.classify_at_scale``); the default "
                                                "is the span the bent tip bridges, offset + "
                                                "``TIP_REACH_MM``.")
    max_triangles: int = option(2_000_000, "the cap on a part's planning memory, as the "
                                           "triangles of one shell (about 1 kB each, a shell "
                                           "4 kB): a file over it is refused before the work",
                                lo=1, hi=20_000_000,
                                doc="The estimate is ``planning.budget``'s.")
    max_quadruples: int = option(1_000_000, "most valid quadruples kept (beyond: a reproducible "
                                            "random sample of this many; each costs ~200 B of "
                                            "memory)", lo=1, hi=1 << 28, validate=False,
                                 doc="The sample is ``quadruples.find_quadruples``'.")

    def _relations(self):
        _check(self, "distance_factor", 0.0 < self.distance_factor <= 1.0,
               f"must be in (0, 1], got {self.distance_factor}")

    @property
    def feature_scale_m(self) -> float:
        """Length below which outline features are ignored when classifying, m (0: never)."""
        if self.feature_scale_mm is None:
            return self.offset_m + TIP_REACH_MM * 1e-3
        return self.feature_scale_mm * 1e-3

    @property
    def wire_radius_m(self) -> float:
        """Radius of the gripper wires, m."""
        return 0.5e-3 * self.wire_diameter_mm

    @property
    def offset_m(self) -> float:
        """Outward offset of the outline: wire radius + clearance, metres."""
        return (0.5 * self.wire_diameter_mm + self.clearance_mm) * 1e-3


@documented
@dataclass(frozen=True)
class SceneParams(_Checked):
    """Parameters of the physics scene (the wire itself is ``PlanParams.wire_diameter_mm``)."""

    coacd_threshold: float = option(0.05, "CoACD concavity threshold (smaller: more pieces)",
                                    lo=0.01, hi=1)
    max_hull_vertices: int = option(64, "most vertices of one convex piece", lo=4, hi=256)
    max_pieces: int = option(32, "most convex pieces (CoACD merges beyond it)", lo=1, hi=512)
    density_kg_m3: float = option(4500.0, "part density, kg/m^3 (green binder-jet steel)",
                                  lo=10.0, hi=30000.0)
    friction: float = option(0.8, "sliding friction of part, wires and bed", lo=0.0, hi=5.0)
    tip_length_mm: float | None = option(None, "bent tip length, mm (default: offset + 3 mm, "
                                               "reaching 3 mm under the part)",
                                         lo=0.1, hi=200.0)
    tip_gap_mm: float = option(0.5, "gap between the tip's top and the part's bottom at the "
                                    "start, mm", lo=0.0, hi=20.0)
    wire_length_mm: float = option(40.0, "length of the vertical wire segment, mm",
                                   lo=1.0, hi=2000.0)
    hull_tolerance_mm: float = option(0.01, "convex pieces: faces coplanar to within this "
                                            "are merged, mm (0: as decomposed)",
                                      lo=0.0, hi=1.0,
                                      doc="Merged before a piece becomes a collision mesh "
                                          "(``decompose.merge_coplanar``).")
    contact_gap_mm: float = option(0.05, "contacts with bed and wires are looked for this "
                                         "far apart and act once touching, mm",
                                   lo=0.0, hi=5.0,
                                   doc="MuJoCo's geom ``gap``: a contact is found that far "
                                       "apart and acts only once the surfaces touch; contacts "
                                       "that do not touch cost contact slots, not constraint "
                                       "rows.")
    bed: str = option("powder", "powder: the part is held in its printed pose until the tips "
                                "carry it (the printer's build box); plate: it rests bare on "
                                "a plate in the pose it settles to", choices=BEDS,
                      from_grasps=True,
                      doc="In powder (the paper's setting) the loose powder around the part "
                          "holds it, neither tipping nor sliding (its orientation and its "
                          "position in the plane pinned, its height free, resting on the bed "
                          "below), until the tips carry ``SimParams.pickup_share`` of its "
                          "weight; then it is released and free. On a plate or tray it rests "
                          "in whatever pose it settles to (``--orientation flat`` puts it on "
                          "its largest stable face); a part that still moves while settling "
                          "gets a note.")
    collider_tolerance_mm: float = option(0.1, "convex pieces may bulge this far past the part "
                                               "near a hook before they are refined there, mm",
                                          lo=0.001, hi=10.0,
                                          doc="Near a hook: within 2 mm of its wire or tip; "
                                              "beyond it, or where a wire or tip starts inside "
                                              "a piece, the pieces are refined there "
                                              "(``physics.colliders``).")
    bed_tolerance_mm: float = option(0.05, "convex pieces meet the bed within this where the "
                                           "part does, else they are corrected, mm",
                                     lo=0.001, hi=10.0,
                                     doc="Corrected: the part's resting vertices added to the "
                                         "nearest pieces.")
    refine_pieces: int = option(32, "most convex pieces added by refining them at the hooks "
                                    "(0: check only)", lo=0, hi=1024)
    refine_s: float = option(120.0, "most seconds the refinement at the hooks takes per part",
                             lo=0.0, hi=86400.0,
                             doc="A refinement stopped by it is not cached.")


@documented
@dataclass(frozen=True)
class SimParams(_Checked):
    """Parameters of the lift simulation and of the verdicts."""

    backend: str = option("auto", "auto: CUDA if present, else MuJoCo C on all cores; cuda; "
                                  "cpu: mujoco_warp on Warp's CPU device; mujoco: MuJoCo C",
                          choices=BACKENDS)
    timestep_s: float = option(0.0005, "physics timestep, s", lo=1e-5, hi=0.02)
    settle_s: float = option(0.1, "rest before the hooks start rising, s", lo=0.0, hi=10.0)
    lift_speed_mm_s: float = option(100.0, "hook rise speed, mm/s", lo=0.1, hi=10000.0)
    lift_height_mm: float = option(800.0, "total hook rise, mm; then the hooks hold",
                                   lo=0.1, hi=10000.0)
    lift_ramp_s: float = option(0.1, "time the hooks take to speed up to the lift speed and to "
                                     "brake from it to rest at the top, s (constant "
                                     "accelerations; 0: within one timestep)", lo=0.0, hi=100.0,
                                doc="Each ramp covers ``lift_speed x lift_ramp_s / 2`` of the "
                                    "rise, the two at most the whole rise "
                                    "(``drive.LiftMotion``).")
    lift_s: float = option(10.0, "simulated seconds in all (settle + rise + hold)",
                           lo=0.01, hi=1000.0, doc="Longer than ``settle_s``.")
    fall_threshold_mm: float = option(5.0, "drop of the part relative to the wires, once they "
                                           "carry it, that counts as a fall, mm",
                                      lo=0.01, hi=1000.0,
                                      doc="Relative to the mean wire height, since the "
                                          "pick-up.")
    pickup_share: float = option(0.9, "share of the part's weight the tips must carry for it "
                                      "to count as picked up (in powder: released)",
                                 lo=0.01, hi=1.0,
                                 doc="Of the part's weight (a trial's density included; in "
                                     "powder with the carrier's): the hooks carry at least "
                                     "this share and the bed no more than the rest, for "
                                     "``pickup_hold_s``; falls are measured from there.")
    pickup_hold_s: float = option(0.002, "how long the tips must carry that share for the "
                                         "part to count as picked up, s", lo=0.0, hi=1.0,
                                  doc="So that a kick of a step or two (a wire touching a "
                                      "piece as the hooks start) is no pick-up.")
    tilt_threshold_deg: float = option(10.0, "rotation from the settled orientation that "
                                             "counts as a tilt, degrees", lo=0.01, hi=180.0)
    max_speed_m_s: float = option(20.0, "a part faster than this is unstable (runaway), m/s",
                                  lo=0.01, hi=1e4)
    marginal_tilt_deg: float = option(2.0, "a success whose tilt came this near the tilt "
                                           "threshold is marginal, degrees",
                                      lo=0.0, hi=field_bound("tilt_threshold_deg"),
                                      doc="See ``physics/marginal.py``.")
    marginal_slip_mm: float = option(1.0, "a success whose drop came this near the fall "
                                          "threshold is marginal, mm",
                                     lo=0.0, hi=field_bound("fall_threshold_mm"),
                                     doc="Its largest drop since the pick-up.")
    marginal_spin_deg_s: float = option(10.0, "a tilt that crossed its threshold turning slower "
                                              "than this is marginal, degrees/s",
                                        lo=0.0, hi=1e5)
    marginal_drop_mm_s: float = option(10.0, "a fall that crossed its threshold sliding slower "
                                             "than this is marginal, mm/s", lo=0.0, hi=1e5,
                                       doc="A fall after the pick-up, sliding down relative "
                                           "to the wires.")
    max_worlds: int = option(16384, "most worlds stepped at once (the Warp pool's size)",
                             lo=1, hi=1 << 22,
                             doc="Before the memory budget; the grasps stream through the "
                                 "pool, and MuJoCo C takes them this many at a time.")
    max_combinations: int | None = option(None, "validate a reproducible random subset of "
                                                "this many quadruples (default: all)",
                                          lo=1, hi=1 << 31)
    seed: int = option(0, "seed of that subset", lo=0, hi=(1 << 32) - 1)
    solref_timeconst_s: float = option(0.002, "contact time constant (MuJoCo solref), s",
                                       lo=2e-5, hi=1.0,
                                       doc="At least twice ``timestep_s``.")
    solref_dampratio: float = option(1.0, "contact damping ratio (MuJoCo solref; 1: "
                                          "critically damped, no bounce)", lo=0.05, hi=2.0)
    impratio: float = option(10.0, "friction-to-normal impedance ratio (MuJoCo impratio; "
                                   "larger: friction creeps less)", lo=0.1, hi=1000.0,
                             doc="The elliptic cone's.")
    solver_iterations: int = option(8, "Newton iterations per step at most", lo=1, hi=1000)
    ls_iterations: int = option(50, "line-search iterations per Newton iteration at most",
                                lo=1, hi=1000)
    nconmax: int | None = option(None, "contacts per world (default: sized from the scene)",
                                 lo=1, hi=1 << 20,
                                 doc="An overflow reruns the batch with doubled buffers.")
    njmax: int | None = option(None, "constraint rows per world (default: sized from the "
                                     "scene)", lo=1, hi=1 << 20)
    retire_failed: bool = option(True, "simulate failed grasps to the end (default: park them "
                                       "at the failure; same verdicts, less work)",
                                 invert="--keep-failed",
                                 doc="Verdicts are frozen at the failure either way; "
                                     "simulating every world to the end times the raw "
                                     "physics.")
    deterministic: bool = option(False, "GPU runs repeat bit for bit (mujoco_warp's "
                                        "deterministic mode; slower)",
                                 doc="By default the GPU's contact order varies run to run; "
                                     "Warp CPU and MuJoCo C are deterministic either way.")
    cpu_tail_worlds: int = option(256, "auto on a GPU: the pool's last N running grasps "
                                       "finish on MuJoCo C (0: never)", lo=0, hi=1 << 22,
                                  doc="Once the pool's queue is empty and at most this many "
                                      "grasps are still running (a GPU step costs about as "
                                      "much for 300 worlds as for 3, a CPU's falls with "
                                      "them).")
    gpu_min_worlds: int | None = option(None, "auto on a GPU: at most N quadruples run on "
                                              "MuJoCo C from the start (default: 64 per core)",
                                        lo=0, hi=1 << 22,
                                        doc="See ``backends.starts_on_cpu``.")
    early_success: bool = option(True, "simulate every grasp for the whole lift (default: a "
                                       "grasp proven steady is decided a success there)",
                                 invert="--full-lift",
                                 doc="Proven steady (``physics/verdicts.py``): picked up, then "
                                     "steady over a window by the four tolerances below, and "
                                     "the window's drift extrapolated over the rest of the "
                                     "lift reaches no threshold; its world stops there, and "
                                     "its max tilt and slip are those up to the decision.")
    steady_window_s: float = option(0.25, "early success: a picked-up part must stay steady "
                                          "over this window, s", lo=0.001, hi=100.0,
                                    doc="At least two timesteps.")
    steady_drift_mm: float = option(0.01, "early success: largest change of the part's height "
                                          "relative to the wires over the window, mm",
                                    lo=0.0, hi=100.0)
    steady_rotation_deg: float = option(0.01, "early success: largest rotation over the "
                                              "window, degrees", lo=0.0, hi=90.0)
    steady_speed_mm_s: float = option(10.0, "early success: largest speed relative to the "
                                           "hooks in the window, mm/s", lo=0.0, hi=1e4)
    steady_spin_deg_s: float = option(1.0, "early success: largest angular speed in the "
                                           "window, degrees/s", lo=0.0, hi=1e5)
    settle_once: bool = option(True, "every world settles on its own (default: one world "
                                     "settles, every world starts from its state)",
                               invert="--settle-each-world",
                               doc="``physics/settle.py``: every world settles on its own "
                                   "anyway if the part moved more than half the tip gap while "
                                   "settling.")

    def _relations(self):
        _check(self, "lift_s", self.lift_s > self.settle_s,
               f"must be longer than {flag_of(SimParams, 'settle_s')}")
        _check(self, "timestep_s", self.solref_timeconst_s >= 2 * self.timestep_s,
               f"must be at most half the contact time constant ({self.solref_timeconst_s} s)")
        _check(self, "steady_window_s", self.steady_window_s >= 2 * self.timestep_s,
               f"must be at least two timesteps ({2 * self.timestep_s} s)")

    @property
    def nstep(self) -> int:
        """Number of physics steps of one lift."""
        return max(1, int(round(self.lift_s / self.timestep_s)))

    @property
    def pickup_steps(self) -> int:
        """Steps in a row the tips must carry the part for its pick-up (at least one)."""
        return max(1, int(round(self.pickup_hold_s / self.timestep_s)))

    @property
    def steady_steps(self) -> int:
        """Steps of the early success rule's window (0: the rule is off)."""
        if not self.early_success:
            return 0
        return max(2, int(round(self.steady_window_s / self.timestep_s)))


_AT_LEAST_ONE_TRIAL = Bound("max(``trials``, 1)", lambda p: max(p.trials, 1))


@documented
@dataclass(frozen=True)
class TrialParams(_Checked):
    """The ranking: perturbed trials of the grasps and the error ranges they draw from.

    Each trial lifts a grasp once more under errors a real cell has; a grasp's success
    probability is its share of successful trials. Trial ``k`` draws the same errors for every
    grasp (common random numbers, seeded by ``trial_seed`` and ``k``), so grasps are compared
    under the same conditions, and a grasp's trials do not depend on which others are ranked.
    With every range at zero (sigmas and spreads 0, the friction and tip-gap ranges a single
    value equal to ``--friction`` and ``--tip-gap-mm``) each trial is the nominal lift. The
    errors' defaults are estimates of a cell's, not measurements of one.

    The grasps are raced (``physics/race.py``): each starts with ``trials`` trials; after
    every round the grasps whose 95 % interval lies below the leader's are dropped and the
    others get more trials, until the leader is robust, none can be, or a limit is reached.
    """

    trials: int = option(8, "perturbed trials per ranked grasp in the race's first round "
                            "(0: no ranking)", lo=0, hi=4096,
                         doc="With ``race`` off: the only round.")
    race: bool = option(True, "every ranked grasp gets exactly --trials trials, in one round "
                              "(default: race them: more trials for the grasps still in the "
                              "lead until one is robust)", invert="--fixed-trials")
    robust_p_lower: float = option(0.9, "a grasp is robust when the 95 %% lower bound of its "
                                        "success probability reaches this; the race stops "
                                        "there", lo=0.01, hi=0.99)
    max_trials: int = option(256, "most trials one grasp gets in the race",
                             lo=_AT_LEAST_ONE_TRIAL, hi=1 << 16)
    trial_budget: int = option(16000, "most trial lifts of the ranking in all, every round "
                                      "and grasp", lo=_AT_LEAST_ONE_TRIAL, hi=1 << 31,
                               doc="The first round included: beyond it, the first round "
                                   "takes fewer grasps.")
    rank_top: int = option(1000, "run: rank at most N nominal successes, those with the "
                                 "largest nominal margin", lo=1, hi=1 << 22, validate=False,
                           doc="``validate`` ranks every given grasp.")
    ranking_size: int = option(20, "grasps listed in results.json's ranking", lo=0,
                               hi=1 << 22)
    trial_seed: int = option(0, "seed of the trials' draws", lo=0, hi=(1 << 32) - 1)
    hook_error_mm: float = option(0.3, "hook position error per axis, standard "
                                       "deviation, mm", lo=0.0, hi=10.0,
                                  doc="Per axis in the plane, for each hook.")
    tip_yaw_error_deg: float = option(3.0, "bent-tip direction error, standard "
                                           "deviation, degrees", lo=0.0, hi=45.0)
    part_yaw_error_deg: float = option(1.0, "yaw of the part in the bed, standard "
                                            "deviation, degrees", lo=0.0, hi=45.0,
                                       doc="Applied as a rotation of the four hooks about the "
                                           "part's centre of mass.")
    tip_gap_min_mm: float = option(0.2, "least tip start gap under the part, mm",
                                   lo=0.0, hi=20.0,
                                   doc="Each tip's start gap is uniform in ``tip_gap_min_mm`` "
                                       "to ``tip_gap_max_mm``, whatever ``--tip-gap-mm`` (the "
                                       "nominal, against which the verdicts judge the drop: a "
                                       "tip that starts lower shows its extra gap as drop, as "
                                       "the cell would see it).")
    tip_gap_max_mm: float = option(1.0, "largest tip start gap under the part, mm",
                                   lo=field_bound("tip_gap_min_mm"), hi=20.0)
    friction_min: float = option(0.5, "least part-wire friction", lo=0.0, hi=5.0,
                                 doc="The part-wire friction is uniform in ``friction_min`` to "
                                     "``friction_max``, whatever ``--friction``; the part-bed "
                                     "friction stays ``--friction``.")
    friction_max: float = option(1.0, "largest part-wire friction",
                                 lo=field_bound("friction_min"), hi=5.0)
    density_error: float = option(0.15, "part density uniform in 1 +- this, as a "
                                        "fraction", lo=0.0, hi=0.9,
                                  doc="Mass and inertia together.")
    com_shift: float = option(0.02, "centre-of-mass shift per axis, uniform in +- "
                                    "this fraction of the bounding box", lo=0.0, hi=0.5,
                              doc="The inertia about it is kept.")


# Bumped when the meaning of stored results changes, so that a sweep recomputes them
# (docs/architecture.md, "Results versions", says what each changed).
RESULTS_VERSION = 9


@dataclass(frozen=True)
class Config:
    """All parameters of one run; saved as JSON beside every result."""

    plan: PlanParams = field(default_factory=PlanParams)
    scene: SceneParams = field(default_factory=SceneParams)
    sim: SimParams = field(default_factory=SimParams)
    trials: TrialParams = field(default_factory=TrialParams)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def params_hash(self) -> str:
        """Hash of every parameter that changes a result (for sweep resume)."""
        d = self.to_dict()
        # These change speed or run-to-run bits, not what the results mean.
        same = ("backend", "max_worlds", "retire_failed", "deterministic", "cpu_tail_worlds",
                "gpu_min_worlds", "settle_once")
        d["sim"] = {k: v for k, v in d["sim"].items() if k not in same}
        d["trials"].pop("ranking_size")  # how many results.json lists, not what they are
        d["plan"].pop("max_triangles")  # which files are planned, not their results
        d["results_version"] = RESULTS_VERSION
        blob = json.dumps(d, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]
