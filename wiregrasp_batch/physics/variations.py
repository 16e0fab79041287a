"""Per-world physics variations of a batch: part-wire friction, part density, centre of mass and
the tips' start heights (the trials of ``trials.py``).

A variation is data (:class:`WorldVariation`, NumPy). MuJoCo C gets one ``MjModel`` per distinct
variation (:func:`host_models`); the Warp backends get the same numbers as per-world fields of
the device model (:func:`put_variation`): mujoco_warp reads each batched Model field (those whose
shape starts with ``*``) as ``field[worldid % field.shape[0]]``, so an (nworld, ...) array gives
every world its own value, in one Model and one batch. A pool that streams more grasps than it
has worlds keeps every grasp's values apart (:func:`grasp_fields`) and gives a world its grasp's
when it starts it (``lift_kernels.RESET_ROWS``). The tips' start heights are per-grasp
mocap poses (:func:`tip_z`), not model fields.

Friction: MuJoCo (C and Warp) gives a contact the larger of its two geoms' friction. The part's
geoms get sliding friction 0 and the wires the trial's value, so a part-wire contact has exactly
the trial's friction and a part-bed contact keeps the bed's. Density scales the part's mass and
inertia together; the centre-of-mass shift moves ``body_ipos`` (the inertia about the new centre
is kept). The quantities MuJoCo derives from them (subtree masses, the inverse weights that scale
the contacts' softness) are recomputed by ``mj_setConst`` on the host, once per distinct
variation, and the Warp fields are copied from those models: both backends run the same numbers.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

# The Model fields a variation changes (host MjModel and mujoco_warp Model alike).
FIELDS = ("geom_friction", "body_mass", "body_subtreemass", "body_inertia", "body_ipos",
          "body_invweight0", "dof_invweight0")


@dataclass(frozen=True)
class WorldVariation:
    """The physics of each world of a batch, where it differs from the scene's.

    Attributes
    ----------
    friction : (n,) float64
        Part-wire sliding friction coefficient.
    density_scale : (n,) float64
        Factor on the part's density (its mass and inertia).
    com_shift_m : (n, 3) float64
        Shift of the part's centre of mass in the part frame, m.
    tip_dz_m : (n, 4) float64
        Change of each tip's start height from the scene's, m (negative: a larger gap).
    """

    friction: np.ndarray
    density_scale: np.ndarray
    com_shift_m: np.ndarray
    tip_dz_m: np.ndarray

    def __len__(self) -> int:
        return len(self.friction)

    def take(self, rows) -> WorldVariation:
        """The variation of some worlds (``rows``: indices or a slice)."""
        return WorldVariation(self.friction[rows], self.density_scale[rows],
                              self.com_shift_m[rows], self.tip_dz_m[rows])


def tip_z(info, variation: WorldVariation | None):
    """Start height of the tips' axes, m: the scene's (a float) or, with a variation, (n, 4)
    per world and hook."""
    if variation is None:
        return info.tip_z_m
    return info.tip_z_m + np.asarray(variation.tip_dz_m, np.float64)


def rest_loads(info, variation: WorldVariation | None, n: int) -> np.ndarray:
    """(n,) float64: the bed's load under each world's part at rest, N (the pick-up's
    reference): the part's weight, scaled by a trial's density, and the powder carrier's."""
    if variation is None:
        return np.full(n, info.rest_load_n)
    part = info.rest_load_n - info.carrier_weight_n
    return part * np.asarray(variation.density_scale, np.float64) + info.carrier_weight_n


def model_keys(variation: WorldVariation) -> np.ndarray:
    """(n, 5) float64: the model parameters of each world (friction, density scale, centre of
    mass shift); worlds with equal rows share one model."""
    v = variation
    return np.column_stack([v.friction, v.density_scale, v.com_shift_m])


def _varied_model(mjm, info, key):
    """A copy of ``mjm`` with one world's model parameters (``key``, a row of
    :func:`model_keys`) and its derived constants recomputed. The scene's own parameters give
    an unchanged copy (no recomputation)."""
    import mujoco

    m = copy.copy(mjm)
    friction, scale, shift = float(key[0]), float(key[1]), np.asarray(key[2:5])
    b = info.part_body
    wires = np.asarray(info.wire_geoms)
    part = np.arange(mjm.body_geomadr[b], mjm.body_geomadr[b] + mjm.body_geomnum[b])
    if (scale == 1.0 and not shift.any() and np.all(mjm.geom_friction[wires, 0] == friction)
            and np.all(mjm.geom_friction[part, 0] == friction)):
        return m
    m.geom_friction[part, 0] = 0.0
    m.geom_friction[wires, 0] = friction
    m.body_mass[b] *= scale
    m.body_inertia[b] *= scale
    m.body_ipos[b] += shift
    mujoco.mj_setConst(m, mujoco.MjData(m))
    return m


def host_models(mjm, info, variation: WorldVariation):
    """One MjModel per distinct model variation (MuJoCo C).

    Returns
    -------
    models : list of mujoco.MjModel
        Copies of ``mjm`` (its options, e.g. auto-reset off, kept).
    which : (n,) int
        The model of each world.
    """
    keys, which = np.unique(model_keys(variation), axis=0, return_inverse=True)
    return [_varied_model(mjm, info, k) for k in keys], np.asarray(which).ravel()


def variation_fields(mjm, info, variation: WorldVariation) -> dict:
    """The per-world values of :data:`FIELDS`: name -> (n, ...) float64 host array, from
    :func:`host_models`."""
    models, which = host_models(mjm, info, variation)
    return {name: np.stack([getattr(m, name) for m in models])[which] for name in FIELDS}


def grasp_fields(m, mjm, info, variation: WorldVariation) -> dict:
    """The per-grasp values of :data:`FIELDS` on the current Warp device: name -> (n, ...)
    array of the mujoco_warp Model ``m``'s dtype, one row per grasp of ``variation``."""
    import warp as wp

    return {name: wp.array(values.astype(np.float32), dtype=getattr(m, name).dtype)
            for name, values in variation_fields(mjm, info, variation).items()}


def put_variation(m, fields: dict, nworld: int) -> dict:
    """Give each of ``nworld`` worlds of the mujoco_warp Model ``m`` its own :data:`FIELDS`
    (arrays of ``nworld`` rows on the current Warp device, at first the first grasps' of
    ``fields``: :func:`grasp_fields`), replacing the shared ones. Call it before the batch's
    graph is captured. Returns name -> (the grasps' values, the worlds' field)."""
    import warp as wp

    out = {}
    for name, per_grasp in fields.items():
        rows = per_grasp.numpy()[np.arange(nworld) % per_grasp.shape[0]]
        setattr(m, name, wp.array(rows, dtype=per_grasp.dtype))
        out[name] = (per_grasp, getattr(m, name))
    return out
