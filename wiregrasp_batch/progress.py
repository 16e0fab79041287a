"""Progress of long work, reported to a callback: the library itself never draws anything.

``prepare``, ``validate`` and ``run_sweep`` take ``progress``, a callable that receives one
:class:`ProgressEvent` at a time (None: nothing is reported). The command line turns the events
into one progress display on a terminal; tests and scripts pass their own callback or none.
"""

from __future__ import annotations

from dataclasses import dataclass

STAGES = ("decompose", "compile", "validate", "trials", "part")


@dataclass(frozen=True)
class ProgressEvent:
    """One step of a long stage.

    Attributes
    ----------
    stage : str
        'decompose' (CoACD: 0 of 1 at the start, labelled with its search's progress while it
        runs, 1 of 1 at the end), 'compile' (on Warp the
        first step, which loads or compiles the kernels: 0 then 1 of 1; MuJoCo C compiles
        nothing), 'validate' (``done`` grasps decided of ``total``), 'trials' (a ranking
        round: ``done`` trials decided of ``total``, labelled with the round) or 'part' (a
        sweep: ``done`` parts finished of ``total``).
    done : int
        Units finished.
    total : int or None
        Units in all (None: unknown).
    fraction : float or None
        Share of the stage's work done, 0..1, where it differs from done / total: for
        'validate' and 'trials', the simulated steps of every grasp (a grasp is decided early
        when it fails or is proven steady), which is what the time goes into.
    label : str
        What is being worked on: a part's or a body's name, 'cached', a ranking's round,
        CoACD's round of splitting.
    """

    stage: str
    done: int
    total: int | None = None
    fraction: float | None = None
    label: str = ""


def emit(progress, stage: str, done: int, total: int | None = None,
         fraction: float | None = None, label: str = "") -> None:
    """Send one event to ``progress`` (a callable, or None for no report)."""
    if progress is not None:
        progress(ProgressEvent(stage, int(done), None if total is None else int(total),
                               fraction, label))
