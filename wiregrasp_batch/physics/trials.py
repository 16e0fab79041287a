"""Perturbed trials of grasps: seeded draws of a real cell's errors, and the worlds they make.
Pure NumPy.

Trial ``k`` draws its errors from ``numpy.random.default_rng([trial_seed, k])``: the same for
every grasp (common random numbers: grasps are ranked under the same conditions, and a grasp's
trials do not depend on which others are ranked) and the same first trials whatever K. Each
trial of each grasp is one world; the worlds of a grasp are consecutive (world ``g * K + k``).

Per trial (the ranges and their defaults: ``params.TrialParams``):

* the part's yaw in the bed, as a rotation of the four hooks by its opposite about the part's
  centre of mass (the part frame is the part's own);
* per hook, a position error in the plane (Gaussian per axis) and a bent-tip direction error
  (Gaussian), added after that rotation;
* per hook, the tip's start gap under the part (uniform);
* part-wire friction (uniform), a density factor (uniform about 1) and a centre-of-mass shift
  (uniform per axis, a fraction of the bounding box): model variations,
  ``variations.WorldVariation``.

Every draw is a zero-mean error times its range or a value in its range, so ranges at zero give
each trial exactly the nominal grasp (the same bits).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wiregrasp_batch.physics.variations import WorldVariation
from wiregrasp_batch.planning.hooks import HookPoses


@dataclass(frozen=True)
class TrialDraws:
    """The errors of K trials (the same for every grasp).

    Attributes
    ----------
    hook_dxy_m : (K, 4, 2) float64
        Hook position errors, m.
    tip_dyaw_rad : (K, 4) float64
        Tip direction errors, rad.
    part_yaw_rad : (K,) float64
        The part's yaw in the bed, rad.
    tip_gap_m : (K, 4) float64
        Each tip's start gap under the part, m.
    friction : (K,) float64
        Part-wire sliding friction.
    density_scale : (K,) float64
        Factor on the part's density.
    com_shift_m : (K, 3) float64
        Centre-of-mass shift, m, part frame.
    """

    hook_dxy_m: np.ndarray
    tip_dyaw_rad: np.ndarray
    part_yaw_rad: np.ndarray
    tip_gap_m: np.ndarray
    friction: np.ndarray
    density_scale: np.ndarray
    com_shift_m: np.ndarray

    def __len__(self) -> int:
        return len(self.friction)


def draw_trials(params, k: int, extent_m, first: int = 0) -> TrialDraws:
    """Draw the errors of ``k`` trials, trials ``first .. first + k - 1``.

    Parameters
    ----------
    params : params.TrialParams
        Ranges and seed.
    k : int
        Number of trials.
    extent_m : (3,) float
        The part's bounding-box size, m (scales the centre-of-mass shift).
    first : int
        The first trial's number (a race's later rounds draw its next trials).
    """
    p = params
    extent = np.asarray(extent_m, np.float64)
    rows = []
    for i in range(first, first + k):  # one generator per trial: trial i is the same whatever k
        rng = np.random.default_rng([p.trial_seed, i])
        rows.append((
            p.hook_error_mm * 1e-3 * rng.standard_normal((4, 2)),
            math.radians(p.tip_yaw_error_deg) * rng.standard_normal(4),
            math.radians(p.part_yaw_error_deg) * rng.standard_normal(),
            1e-3 * rng.uniform(p.tip_gap_min_mm, p.tip_gap_max_mm, 4),
            rng.uniform(p.friction_min, p.friction_max),
            1.0 + p.density_error * rng.uniform(-1.0, 1.0),
            p.com_shift * extent * rng.uniform(-1.0, 1.0, 3),
        ))
    cols = list(zip(*rows, strict=True)) if rows else [()] * 7
    shapes = ((4, 2), (4,), (), (4,), (), (), (3,))
    arrays = [np.asarray(c, np.float64).reshape((k,) + s) for c, s in zip(cols, shapes,
                                                                          strict=True)]
    return TrialDraws(*arrays)


def trial_poses(poses: HookPoses, draws: TrialDraws, centre_xy) -> HookPoses:
    """The hook poses of every trial of every grasp: (G * K) worlds, grasp-major.

    Parameters
    ----------
    poses : HookPoses
        G nominal grasps.
    draws : TrialDraws
        K trials.
    centre_xy : (2,) float
        The part's centre of mass on XY, m (the part's yaw turns about it).
    """
    k = len(draws)
    xy = np.repeat(poses.xy_m, k, axis=0)  # (G K, 4, 2)
    yaw = np.repeat(poses.yaw_rad, k, axis=0)
    g = len(poses.xy_m)
    # The part turned by +a in the bed is the hooks turned by -a about its centre. Written as
    # xy + (R - I)(xy - c), so that a = 0 adds exact zeros.
    a = -np.tile(draws.part_yaw_rad, g)
    c, s = np.cos(a) - 1.0, np.sin(a)
    rel = xy - np.asarray(centre_xy, np.float64)
    turn = np.stack([c[:, None] * rel[..., 0] - s[:, None] * rel[..., 1],
                     s[:, None] * rel[..., 0] + c[:, None] * rel[..., 1]], axis=-1)
    xy = xy + turn + np.tile(draws.hook_dxy_m, (g, 1, 1))
    yaw = yaw + a[:, None] + np.tile(draws.tip_dyaw_rad, (g, 1))
    return HookPoses(xy_m=xy, yaw_rad=yaw)


def trial_variation(draws: TrialDraws, n_grasps: int, nominal_gap_m: float) -> WorldVariation:
    """The model variation and tip heights of every trial of ``n_grasps`` grasps (grasp-major,
    as :func:`trial_poses`). ``nominal_gap_m``: the scene's tip gap, m."""
    d, g = draws, n_grasps
    return WorldVariation(friction=np.tile(d.friction, g),
                          density_scale=np.tile(d.density_scale, g),
                          com_shift_m=np.tile(d.com_shift_m, (g, 1)),
                          tip_dz_m=np.tile(nominal_gap_m - d.tip_gap_m, (g, 1)))
