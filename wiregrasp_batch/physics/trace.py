"""One grasp's lift step by step: the part's state, the hooks' and every contact with its force.

What to look at before believing a surprising verdict (``scripts/trace_grasp.py`` prints it),
and what the physics tests check the hooks' drive and the contacts with. MuJoCo C steps one world
with ``mj_step`` and the hooks' drive written before every step (``drive.py``), as the Warp
kernels do; :func:`trace_warp` records the same quantities from a Warp world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wiregrasp_batch.physics.drive import drive_state
from wiregrasp_batch.physics.mujoco_c import contact_readings, contact_sensors, no_autoreset
from wiregrasp_batch.physics.tracker import VerdictTracker
from wiregrasp_batch.physics.types import Lift
from wiregrasp_batch.planning.hooks import mocap_pose


@dataclass(frozen=True)
class Trace:
    """A lift recorded every ``every`` steps (n records), SI units.

    Attributes
    ----------
    t : (n,) float
        Time after the recorded step, s.
    pos, quat : (n, 3), (n, 4) float
        The part's position (body origin) and orientation (w, x, y, z).
    vel : (n, 6) float
        The part's linear and angular velocity (free joint qvel: world-frame linear, body-frame
        angular).
    hook_z, hook_vz : (n, 4) float
        The hooks' slide joint positions (rise above their start, m) and velocities (m/s).
    contacts : list of n dict
        Per record: ``geom`` (c, 2) int, ``dist`` (c,) m, ``force`` (c, 3) N in the contact
        frame (normal, then the two tangential components), ``frame`` (c, 3, 3) (rows: normal,
        tangents).
    held : (n,) bool
        Whether the powder still held the part after the step (``scene.py``; False on a
        plate).
    """

    t: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    vel: np.ndarray
    hook_z: np.ndarray
    hook_vz: np.ndarray
    contacts: list
    held: np.ndarray

    def contact_count(self, geoms) -> np.ndarray:
        """(n,) int: contacts per record that touch any of ``geoms``."""
        g = set(int(x) for x in np.ravel(geoms))
        return np.array([sum(int(a) in g or int(b) in g for a, b in c["geom"])
                         for c in self.contacts])


def _record_contacts(mjm, d):
    import mujoco

    n = d.ncon
    geom = np.array([d.contact[i].geom for i in range(n)], np.int64).reshape(n, 2)
    dist = np.array([d.contact[i].dist for i in range(n)], np.float64)
    frame = np.array([np.asarray(d.contact[i].frame).reshape(3, 3) for i in range(n)],
                     np.float64).reshape(n, 3, 3)
    force = np.zeros((n, 3))
    f6 = np.zeros(6)
    for i in range(n):
        mujoco.mj_contactForce(mjm, d, i, f6)
        force[i] = f6[:3]
    return {"geom": geom, "dist": dist, "force": force, "frame": frame}


def trace_mujoco(lift: Lift, hook_xy, hook_yaw, nstep: int, every: int = 1, tip_z=None,
                 start=None) -> Trace:
    """Lift one grasp on MuJoCo C for ``nstep`` steps, recording every ``every`` steps. The
    verdict rule follows it step by step, so that the powder releases the part at the step
    after its pick-up, as in a batch.

    Parameters
    ----------
    hook_xy : (4, 2) float
        Hook positions, m. ``hook_yaw`` (4,): their yaws, rad.
    tip_z : float or (4,) float, optional
        The tips' start heights (default the scene's): unequal tip gaps.
    start : (qpos, qvel), optional
        A state to start from instead of the model's initial state (its hooks' joints are
        overwritten by the drive).
    """
    import mujoco

    mjm, info = no_autoreset(lift.mjm), lift.info
    d = mujoco.MjData(mjm)
    pos0, quat = mocap_pose(np.asarray(hook_xy)[None], np.asarray(hook_yaw)[None],
                            info.tip_z_m if tip_z is None else np.asarray(tip_z))
    d.mocap_pos[:], d.mocap_quat[:] = pos0[0], quat[0]
    if start is not None:
        d.qpos[:], d.qvel[:] = start
    qa, da, ha, hv = info.part_qposadr, info.part_dofadr, info.hook_qposadr, info.hook_dofadr
    dt = float(mjm.opt.timestep)
    rule = VerdictTracker(1, lift.motion, lift.rules, pos0[:, :, 2].mean(axis=1),
                          info.rest_load_n)
    sens = contact_sensors(mjm)
    rec = {k: [] for k in ("t", "pos", "quat", "vel", "hook_z", "hook_vz", "contacts", "held")}
    for s in range(nstep):
        drive_state(d.qpos[None], d.qvel[None], d.qfrc_applied[None], [s], lift.motion, info)
        mujoco.mj_step(mjm, d)
        pen, load = contact_readings(d.sensordata[None, None], sens)
        q = d.qpos[None, None]
        rule.update([(s + 1) * dt], q[..., qa:qa + 3], q[..., qa + 3:qa + 7],
                    d.qvel[None, None, da:da + 6], pen, load)
        if info.powder and rule.t_pickup[0] >= 0:
            d.eq_active[info.powder_eq] = 0
        if (s + 1) % every:
            continue
        rec["held"].append(bool(info.powder and d.eq_active[info.powder_eq]))
        rec["t"].append((s + 1) * dt)
        rec["pos"].append(d.qpos[qa:qa + 3].copy())
        rec["quat"].append(d.qpos[qa + 3:qa + 7].copy())
        rec["vel"].append(d.qvel[da:da + 6].copy())
        rec["hook_z"].append(d.qpos[ha:ha + 4].copy())
        rec["hook_vz"].append(d.qvel[hv:hv + 4].copy())
        rec["contacts"].append(_record_contacts(mjm, d))
    return Trace(**{k: (v if k == "contacts" else np.array(v)) for k, v in rec.items()})


def trace_warp(lift: Lift, hook_xy, hook_yaw, nstep: int, every: int = 1, buffers=(64, 192),
               variation=None) -> list:
    """Lift grasps on Warp's CPU device (``hook_xy`` (k, 4, 2), ``hook_yaw`` (k, 4)), one world
    each, for ``nstep`` steps, recording every ``every`` steps (the steps between replay a
    two-step graph: ``WarpBatch.advance``); failed worlds are not parked.
    Returns one :class:`Trace` per grasp (contact forces from ``mujoco_warp.contact_force``).
    ``buffers``: contacts and constraint rows per world; ``variation``: per-world physics
    (trials), e.g. unequal tip start heights."""
    import mujoco_warp as mjw
    import warp as wp

    from wiregrasp_batch.physics.warp_batch import WarpBatch

    b = WarpBatch(lift, hook_xy, hook_yaw, "cpu", buffers, retire=False, variation=variation)
    mjm, info = lift.mjm, lift.info
    k = len(hook_xy)
    qa, da, ha, hv = info.part_qposadr, info.part_dofadr, info.hook_qposadr, info.hook_dofadr
    dt = float(mjm.opt.timestep)
    rec = [{n: [] for n in ("t", "pos", "quat", "vel", "hook_z", "hook_vz", "contacts", "held")}
           for _ in range(k)]
    force = wp.zeros(b.d.naconmax, dtype=wp.spatial_vectorf, device="cpu")
    ids = wp.array(np.arange(b.d.naconmax, dtype=np.int32), device="cpu")
    done = 0
    while done < nstep:
        n = min(every, nstep - done)
        b.advance(n, nstep)
        done += n
        qpos, qvel = b.d.qpos.numpy(), b.d.qvel.numpy()
        with wp.ScopedDevice("cpu"):
            mjw.contact_force(b.m, b.d, ids, False, force)
        nacon = min(int(b.d.nacon.numpy()[0]), b.d.naconmax)
        cw = b.d.contact.worldid.numpy()[:nacon]
        cg = b.d.contact.geom.numpy()[:nacon]
        cd = b.d.contact.dist.numpy()[:nacon]
        cf = force.numpy()[:nacon, :3]
        fr = b.d.contact.frame.numpy()[:nacon]
        held = (b.d.eq_active.numpy()[:, info.powder_eq] if info.powder
                else np.zeros(k, bool))
        for w in range(k):
            r = rec[w]
            sel = cw == w
            r["held"].append(bool(held[w]))
            r["t"].append(done * dt)
            r["pos"].append(qpos[w, qa:qa + 3].astype(np.float64))
            r["quat"].append(qpos[w, qa + 3:qa + 7].astype(np.float64))
            r["vel"].append(qvel[w, da:da + 6].astype(np.float64))
            r["hook_z"].append(qpos[w, ha:ha + 4].astype(np.float64))
            r["hook_vz"].append(qvel[w, hv:hv + 4].astype(np.float64))
            r["contacts"].append({"geom": cg[sel].astype(np.int64),
                                  "dist": cd[sel].astype(np.float64),
                                  "force": cf[sel].astype(np.float64),
                                  "frame": fr[sel].astype(np.float64).reshape(-1, 3, 3)})
    return [Trace(**{n: (v if n == "contacts" else np.array(v)) for n, v in r.items()})
            for r in rec]
