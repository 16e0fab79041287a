"""Command-line interface: ``python -m wiregrasp_batch {plan,run,validate,...}``.

The parser (its options generated from the parameter dataclasses) and the dispatch to
``commands.run_command``, with Ctrl-C, SIGTERM and errors each ended in one line: bad input or
bad parameters print ``error: <file>: <what is wrong>`` and exit 2.
Only the parser's modules load for ``--help``: ``commands`` (which loads the whole package) is
imported once the options are parsed.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import warnings

from wiregrasp_batch.errors import (
    InputError,
    OutputError,
    ParamError,
    SimulationError,
    one_line,
)
from wiregrasp_batch.files import as_text
from wiregrasp_batch.options import add_param_options
from wiregrasp_batch.params import BACKENDS, PlanParams, SceneParams, SimParams, TrialParams
from wiregrasp_batch.physics.decompose import DecompositionError
from wiregrasp_batch.versions import version_line

log = logging.getLogger("wiregrasp_batch")


def say(kind: str, path, message) -> None:
    """Write one line ``<kind>: <path>: <message>`` to stderr: the message's own lines joined
    (``errors.one_line``), a line break in the file's name written as ``\\n``."""
    where = as_text(os.fspath(path) if isinstance(path, os.PathLike) else str(path))
    where = where.replace("\r", "\\r").replace("\n", "\\n")
    sys.stderr.write(f"{kind}: {where}: {one_line(message)}\n")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit status 2."""

    def error(self, message):
        say("error", self.prog, message)
        sys.exit(2)


def _add_physics_options(p, given_grasps: bool = False) -> None:
    add_param_options(p, SceneParams, "physics scene", given_grasps)
    p.add_argument("--cache-dir", default=None,
                   help="decomposition cache (default $WIREGRASP_CACHE_DIR or "
                        "~/.cache/wiregrasp_batch)")
    add_param_options(p, SimParams, "lift and verdicts")
    add_param_options(p, TrialParams, "ranking: perturbed trials of the grasps", given_grasps)


def _export_arg(value: str):
    """--export-grasp's value: a quadruple index, or 'best'."""
    if value == "best":
        return value
    try:
        k = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a quadruple index or 'best', got {value!r}"
                                         ) from None
    if k < 0:
        raise argparse.ArgumentTypeError(f"must be a quadruple index (0 or more) or 'best', "
                                         f"got {value!r}")
    return k


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="wiregrasp_batch",
                description="Find and prove grasps for four-wire grippers from STL files.")
    p.add_argument("--version", action="version", version=version_line(),
                   help="the tool's version and the MuJoCo, mujoco_warp and Warp it runs on")
    p.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    p.add_argument("--verbose", action="store_true", help="also print the library's info lines")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    pl = sub.add_parser("plan", help="candidate points and every valid quadruple of a part",
                        description="Plan grasps: silhouette, offset contour, candidate points, "
                                    "valid quadruples. Writes plan.json and candidates.png; "
                                    "a file of several bodies gets a folder per body.")
    pl.add_argument("part", help="STL file (binary or ASCII)")
    pl.add_argument("--out", required=True, help="output folder (with several bodies: "
                                                   "OUT/bodies.json and OUT/body_K/)")
    pl.add_argument("--export-grasp", type=_export_arg, action="append", default=[],
                    metavar="K", help="also write quadruple K (the grasp's number) merged "
                                      "with its hooks as GLB and STL, and its hooks as "
                                      "grasp_K.json, validate --grasps input (repeatable); the "
                                      "best grasp comes from the trials' ranking, which plan "
                                      "does not run: use run PART --export-grasp best")
    add_param_options(pl, PlanParams, "planning")

    rn = sub.add_parser("run", help="plan a part, then validate every quadruple in physics",
                        description="Plan, then lift every valid quadruple in one batched "
                                    "simulation and race the successes through perturbed "
                                    "trials. Writes plan.json, candidates.png, results.json, "
                                    "combinations.csv, scene.xml, and best_grasp.png and "
                                    "best_grasp.json (the grasp to send) or failures.png (none "
                                    "succeeded). Exit status 3: no grasp to send; 4: a "
                                    "grasp, but not robust.")
    rn.add_argument("part", help="STL file (binary or ASCII)")
    rn.add_argument("--out", required=True, help="output folder (with several bodies: "
                                                   "OUT/bodies.json and OUT/body_K/)")
    rn.add_argument("--quiet", action="store_true",
                    help="no progress display (there is none either when stderr is not a "
                         "terminal)")
    rn.add_argument("--export-grasp", type=_export_arg, action="append", default=[],
                    metavar="K|best", help="also write quadruple K of the plan (the grasp's "
                                           "number), or the grasp to send (the best-ranked "
                                           "nominal success), merged with its hooks as GLB and "
                                           "STL, and its hooks as grasp_K.json (repeatable)")
    rn.add_argument("--video", action="store_true",
                    help="also render the shown grasp's lift into lift_grasp_N.mp4 (needs "
                         "offscreen OpenGL: EGL or OSMesa, see replay)")
    add_param_options(rn, PlanParams, "planning")
    _add_physics_options(rn)

    va = sub.add_parser("validate", help="validate given hook placements on a part",
                        description="Lift given grasps. GRASPS.json: a grasp file "
                                    "(best_grasp.json, grasp_K.json: its grasps keep their "
                                    "numbers, its placement gives --units and --orientation), "
                                    "or a list of grasps, each a list of four {x_m, y_m, dir: "
                                    "[dx, dy]} in the bed frame (numbered by their place). "
                                    "Exit status 3: no grasp succeeded; 4: none robust.")
    va.add_argument("part", help="STL file")
    va.add_argument("--grasps", required=True, help="GRASPS.json")
    va.add_argument("--out", required=True, help="output folder")
    va.add_argument("--quiet", action="store_true", help="no progress display")
    add_param_options(va, PlanParams, "part and wire", given_grasps=True)
    _add_physics_options(va, given_grasps=True)

    be = sub.add_parser("bench", help="throughput benchmark: Warp vs MuJoCo C, end to end",
                        description="Measure simulation throughput (world-steps/s) of the Warp "
                                    "backend and of MuJoCo C on the same worlds, a part's "
                                    "end-to-end validation and planning. Writes bench.json and "
                                    "bench.md.")
    be.add_argument("--parts", nargs="+", default=None,
                    help="STL files (default: angle_block, shipped with the package)")
    be.add_argument("--out", default="bench_out")
    be.add_argument("--sizes", type=int, nargs="+", default=None,
                    help="nworld sizes (default: 256 to 65536 on a GPU, as memory allows; "
                         "16 64 256 on a CPU)")
    be.add_argument("--nstep", type=int, default=1001, help="Warp steps per size")
    be.add_argument("--mujoco-nstep", type=int, default=200, help="MuJoCo C steps per size")
    be.add_argument("--lift-s", type=float, default=10.0, help="end-to-end simulated seconds")
    be.add_argument("--e2e-combinations", type=int, default=300,
                    help="quadruples of the first part's end to end (0: no end to end)")
    be.add_argument("--rank-top", type=int, default=0,
                    help="a ranking row on the first part: rank its N best nominal successes "
                         "on Warp and on MuJoCo C, side by side (default 0: none)")
    be.add_argument("--trials", type=int, default=8, help="trials per ranked grasp (default 8)")
    be.add_argument("--rank-combinations", type=int, default=None,
                    help="quadruples validated nominally to find those successes (a seeded "
                         "subset; default 4 x --rank-top, 0: all)")
    be.add_argument("--rule-combinations", type=int, default=None,
                    help="grasps of every part's end to end with and without the early success "
                         "rule (--full-lift) side by side (default: every valid quadruple on a "
                         "GPU, 256 on a CPU; 0: none)")
    be.add_argument("--mujoco-combinations", type=int, default=2048,
                    help="on a GPU, of those grasps the seeded subset also run on MuJoCo C with "
                         "the early rule (0: none)")
    be.add_argument("--backend", choices=BACKENDS, default="auto",
                    help="the Warp side of the throughput and end-to-end rows (auto: CUDA "
                         "where present, else Warp CPU; mujoco: Warp CPU there, MuJoCo C for "
                         "the rules rows); the rules rows run as `run --backend` would")
    be.add_argument("--cache-dir", default=None)

    sw = sub.add_parser("sweep", help="run many STL files, resumable, into results.sqlite",
                        description="Plan and validate every STL file under the given folders "
                                    "or globs into OUT/results.sqlite. Rerunning skips parts "
                                    "already done with the same parameters.")
    sw.add_argument("inputs", nargs="+", metavar="DIR_OR_GLOB")
    sw.add_argument("--out", required=True)
    sw.add_argument("--retry-errors", action="store_true", help="retry parts that failed")
    sw.add_argument("--workers", type=int, default=None,
                    help="CPU workers planning/decomposing ahead (default: cores - 1)")
    sw.add_argument("--ahead", type=int, default=None,
                    help="prepared parts that may wait for the validation, each held in "
                         "memory (default: --workers; 0: no part is prepared while one is "
                         "validated; local sweeps)")
    sw.add_argument("--ray", default=None, metavar="auto|ADDRESS",
                    help="run each part as a Ray task (one GPU each where GPUs exist)")
    sw.add_argument("--quiet", action="store_true",
                    help="no progress display (none either when stderr is not a terminal; "
                         "--verbose logs a line per part)")
    sw.add_argument("--wait", action="store_true",
                    help="if another sweep is writing into OUT, wait for it (default: refuse)")
    add_param_options(sw, PlanParams, "planning")
    _add_physics_options(sw)

    rl = sub.add_parser("replay", help="render a grasp's lift from a run's output as a video",
                        description="Lift one grasp of a run or validate output folder again "
                                    "(its results.json: the part, the parameters, the hooks) "
                                    "and render it offscreen into an H.264 MP4, the camera "
                                    "following "
                                    "the part, the failure marked. Needs offscreen OpenGL: EGL "
                                    "(MUJOCO_GL=egl, the default) or OSMesa (MUJOCO_GL=osmesa).")
    rl.add_argument("dir", metavar="DIR", help="a run or validate --out folder (or its body_K)")
    rl.add_argument("--grasp", type=int, default=None,
                    help="the grasp's number (default: the grasp to send, else the first)")
    rl.add_argument("--out", default=None, help="the video (default DIR/lift_grasp_N.mp4)")
    rl.add_argument("--seconds", type=float, default=None,
                    help="simulated seconds to show (default: until 1 s after the grasp's "
                         "decision)")
    rl.add_argument("--fps", type=float, default=30.0, help="frames per simulated second")
    rl.add_argument("--pieces", action="store_true",
                    help="also draw the convex pieces the physics collides, translucent over "
                         "the part's mesh")
    rl.add_argument("--cache-dir", default=None, help="decomposition cache")

    rp = sub.add_parser("report", help="HTML report and CSVs of a sweep",
                        description="Write OUT/report/index.html, parts.csv, combinations.csv.")
    rp.add_argument("out", metavar="OUT")
    return p


class _OneLineLog(logging.Handler):
    """The library's log records as one line each on stderr: ``warning: <file>: <message>``."""

    def __init__(self, path, level):
        super().__init__(level)
        self.path = path

    def emit(self, record):
        say(record.levelname.lower(), self.path, record.getMessage())


class ForeignWarnings:
    """The warnings of the libraries while a command runs (Python's ``warnings``: NumPy's
    RuntimeWarnings among them; MuJoCo C's, through :meth:`mujoco`), counted by source and
    said in one line at its end (:meth:`summary`), never printed as they come: a library's
    warning is several lines of its own format, repeated."""

    def __init__(self):
        self.counts = {}  # source -> warnings
        self.first = None  # the first one, "source: text"

    def add(self, source: str, text) -> None:
        self.counts[source] = self.counts.get(source, 0) + 1
        if self.first is None:
            self.first = f"{source}: {one_line(text)}"

    def python(self, message, category, filename, lineno, file=None, line=None) -> None:
        """A ``warnings.showwarning`` that counts instead of printing."""
        self.add(category.__name__, message)

    def mujoco(self, text) -> None:
        """MuJoCo C's warning callback (``mujoco.set_mju_user_warning``)."""
        self.add("MuJoCo", text)

    def summary(self) -> str | None:
        """The one line of what was caught (None: nothing)."""
        n = sum(self.counts.values())
        if not n:
            return None
        by = ", ".join(f"{k} {v}" for k, v in self.counts.items())
        return f"{n} warning{'s' if n > 1 else ''} from the libraries ({by}); the first: " \
               f"{self.first}"


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that it unwinds like Ctrl-C: a sweep kills its
    workers on the way out, the store rolls back a part not yet committed."""


class _Signals:
    """Ctrl-C and SIGTERM for the length of a command (main thread only): each raises in the
    main thread (KeyboardInterrupt, :class:`Terminated`) and is remembered, so that a command
    whose code swallowed the exception (a library catching it) still ends as interrupted."""

    def __init__(self):
        self.caught = []  # the signal numbers received
        self.old = {}
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                self.old[signum] = signal.signal(signum, self._raise)

    def _raise(self, signum, frame):
        self.caught.append(signum)
        raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()

    def restore(self) -> None:
        for signum, handler in self.old.items():
            signal.signal(signum, handler)


def _interrupted(path, term: bool) -> int:
    say("error", path, "terminated" if term else "interrupted")
    return 128 + (signal.SIGTERM if term else signal.SIGINT)


def subject(a) -> str:
    """What a command's lines name: its part, its folder (``replay DIR``, ``report OUT``), or
    its ``--out``."""
    return (getattr(a, "part", None) or getattr(a, "dir", None) or getattr(a, "out", None)
            or "wiregrasp_batch")


def main(argv=None, where=None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``); returns its exit status.
    ``where``: a one-item list given the name the command's lines use (:func:`subject`), for
    a line said after this returns (``__main__``: a signal as the process exits)."""
    signals = _Signals()
    where = where if where is not None else ["wiregrasp_batch"]
    try:
        try:
            return _run(argv, signals, where)
        finally:
            signals.restore()
    except KeyboardInterrupt as e:  # one arriving as the command ends (or while parsing)
        return _interrupted(where[0], isinstance(e, Terminated))


def _run(argv, signals: _Signals, where: list) -> int:
    a = build_parser().parse_args(argv)
    path = subject(a)
    where[0] = path
    level = logging.INFO if a.verbose else logging.WARNING
    handler = _OneLineLog(path, level)
    log.addHandler(handler)
    log.setLevel(level)
    log.propagate = False
    caught = ForeignWarnings()
    try:
        try:
            from wiregrasp_batch import commands  # loads the whole package: not for --help

            with warnings.catch_warnings():  # restores showwarning after the command
                warnings.showwarning = caught.python
                code = commands.run_command(a, caught.mujoco)
        finally:  # before the line that ends the command, if one does
            if caught.summary() is not None:
                say("warning", path, caught.summary())
    except KeyboardInterrupt as e:  # Ctrl-C, or SIGTERM (after the sweep's workers are gone)
        return _interrupted(path, isinstance(e, Terminated))
    except Exception as e:
        if signals.caught:  # an error raised while a Ctrl-C or SIGTERM unwound the command
            return _interrupted(path, signals.caught[-1] == signal.SIGTERM)
        return _error_line(a, path, e)
    finally:
        log.removeHandler(handler)
    if signals.caught:  # a Ctrl-C that some library swallowed: still an interruption
        return _interrupted(path, signals.caught[-1] == signal.SIGTERM)
    return code


def _error_line(a, path, e: Exception) -> int:
    """The one line of an error that ended a command; returns the exit status (2: bad input
    or parameters; 1: an output that cannot be written, a failed decomposition or simulation,
    an internal error)."""
    if isinstance(e, InputError):
        say("error", e.path, e.message)
        return 2
    if isinstance(e, ParamError):
        say("error", path, e)
        return 2
    if isinstance(e, OutputError):  # a full disk, a read-only folder: what failed, in its words
        say("error", e.path, e.message)
        return 1
    if isinstance(e, (DecompositionError, SimulationError)):
        say("error", path, e)
        return 1
    if isinstance(e, OSError) and e.filename is not None and not a.debug:
        say("error", os.fsdecode(e.filename), e.strerror)
        return 1
    return _internal(a, path, e)


def _internal(a, path, e) -> int:
    """An internal error: one line unless --debug."""
    if a.debug:
        raise e
    say("error", path, f"internal error: {type(e).__name__}: {e} (rerun with --debug for the "
                       f"traceback)")
    return 1
