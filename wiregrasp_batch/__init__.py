"""wiregrasp_batch: find and prove grasps for four-wire grippers.

Planning (silhouette -> offset contour -> candidate points -> quadruples) is pure NumPy/OpenCV;
validation steps every quadruple at once in one batched mujoco_warp world (or MuJoCo C).

The public API::

    import wiregrasp_batch as wg

    config = wg.Config(plan=wg.PlanParams(orientation="flat"), sim=wg.SimParams(lift_s=2))
    raw, plan = wg.plan("part.stl", config)          # planning only, the whole file
    prepared = wg.prepare("part.stl", config)        # plan + hook poses + convex pieces
    validation = wg.validate(prepared, config)       # the batched lift
    validation.result.counts                         # {'success': ..., 'fall': ..., ...}
    ranking = wg.rank(prepared, validation, config)  # perturbed trials of the successes
    ranking.scores.p_lower[ranking.scores.order]     # success probabilities' lower bounds

    doc = wg.grasp_file(prepared, validation, ranking, config)   # best_grasp.json's document
    wg.write_grasp_file("best_grasp.json", doc)
    given = wg.read_grasps("best_grasp.json")          # its grasps, numbers and placement
    again = wg.prepare("part.stl", config, placements=given.placements, grasp_ids=given.ids)

    for body in wg.split_bodies("plate.stl", config):    # a file of several bodies
        prepared = wg.prepare("plate.stl", config, body=body, progress=print)

docs/api.md has all of it with an example that runs.
"""

import importlib
import os

__version__ = "0.1.0"

# MuJoCo picks its OpenGL backend when it is first imported; this tool renders offscreen (the
# lift videos), so unless the user chose one, EGL, which needs no display.
os.environ.setdefault("MUJOCO_GL", "egl")

# Each public name and the module it comes from, imported on first use (PEP 562): importing
# the package, as ``python -m wiregrasp_batch`` does first, costs nothing.
_PUBLIC = {
    "InputError": "errors", "ParamError": "errors", "SimulationError": "errors",
    "Config": "params", "PlanParams": "params", "SceneParams": "params", "SimParams": "params",
    "TrialParams": "params",
    "Verdict": "physics.verdicts", "count_verdicts": "physics.verdicts",
    "Body": "pipeline", "Prepared": "pipeline", "Ranking": "pipeline", "plan": "pipeline",
    "plan_body": "pipeline", "prepare": "pipeline", "rank": "pipeline",
    "split_bodies": "pipeline", "validate": "pipeline",
    "ProgressEvent": "progress",
    "GivenGrasps": "planning.loading", "read_grasps": "planning.loading",
    "Part": "planning.part", "placement": "planning.placement",
    "grasp_file": "reporting.answer", "choose_best": "reporting.answer",
    "write_grasp_file": "reporting.exports",
}

__all__ = sorted(_PUBLIC)


def __getattr__(name):
    if name not in _PUBLIC:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_PUBLIC[name]}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_PUBLIC))
