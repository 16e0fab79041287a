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

    for body in wg.split_bodies("plate.stl", config):    # a file of several bodies
        prepared = wg.prepare("plate.stl", config, body=body, progress=print)
"""

from wiregrasp_batch.errors import InputError, ParamError, SimulationError
from wiregrasp_batch.params import Config, PlanParams, SceneParams, SimParams, TrialParams
from wiregrasp_batch.physics.verdicts import Verdict, count_verdicts
from wiregrasp_batch.pipeline import (
    Body,
    Prepared,
    Ranking,
    plan,
    plan_body,
    prepare,
    rank,
    split_bodies,
    validate,
)
from wiregrasp_batch.progress import ProgressEvent

__version__ = "0.1.0"

__all__ = ["Body", "Config", "InputError", "ParamError", "PlanParams", "Prepared",
           "ProgressEvent", "Ranking", "SceneParams", "SimParams", "SimulationError",
           "TrialParams", "Verdict", "count_verdicts", "plan", "plan_body", "prepare", "rank",
           "split_bodies", "validate"]
