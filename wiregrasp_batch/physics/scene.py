"""The physics scene as an MjSpec: part, powder bed, four hooks on driven prismatic joints.

Each hook is the paper's: a base, and on it the wire and its bent tip on a **prismatic (slide)
joint along z**. The base is a mocap body placed at the grasp's (x, y, yaw) and the tip's start
height; its pose lives in per-world Data (``mocap_pos``, ``mocap_quat``), so one Model serves
every combination. The slide joint is driven kinematically: its position and velocity are
prescribed (``drive.py``), and a large armature (:data:`HOOK_ARMATURE_KG`) keeps the velocity
through each step whatever the part pushes, so the contact solver sees the hooks moving as they
move. The paper's drive (stiffness and damping 10^4) sags under a load F by F / 10^4 m (18 um
per hook for the 73 g test box); this one does not sag at all.

Collision bits (MuJoCo collides a pair when ``contype_a & conaffinity_b`` or the reverse):
part contype 1 / conaffinity 3, wires 1 / 0, bed 2 / 0: part-bed and part-wire collide,
wire-bed and wire-wire never do, so the tips start buried in the bed just under the part.
The part's geoms carry the contact gap (``SceneParams.contact_gap_mm``): its contacts are found
within that distance and act only once touching, so a resting or carried contact keeps its
identity from step to step.

**The powder** (``SceneParams.bed`` 'powder', the printer's build box): the loose powder around a
green part holds it in its printed pose until the tips lift it out. The scene models it as a weld
(equality ``powder``) between the part and a massless, weightless carrier on a vertical slide
joint: the part's orientation and its position in the plane are pinned, its height is free (it
rests on the bed, and rises when the tips carry it). The weld is active at the start; the
backends switch it off (``eq_active``, per world) from the step after the tips carry
``SimParams.pickup_share`` of the part's weight (``verdicts.py``, the pick-up), and the part is
free from then on. A weld, not a per-step reset of the part's pose, so that the contact solver
sees the powder's forces beside the tips' and the bed's. On a 'plate' there is no weld.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wiregrasp_batch.params import PlanParams, SceneParams, SimParams
from wiregrasp_batch.physics.decompose import merge_coplanar
from wiregrasp_batch.planning.hooks import hook_geometry, yaw_quat

PART_BITS = (1, 3)
WIRE_BITS = (1, 0)
BED_BITS = (2, 0)
# Contact sensor parameters: data = dist only (1 << mjCONDATA_DIST), reduce = mindist, one
# contact: the sensor reads the signed distance of the deepest matching contact, m (0 if none).
CONTACT_SENSOR_MINDIST = [1 << 3, 1, 1]
# Armature of each hook's slide joint, kg: the hook is a velocity source. A contact force F
# changes its velocity by F dt / armature in a step (1 N: 5e-10 m/s at 0.5 ms) and, coasting over
# a 100-step MuJoCo C rollout before its state is written again, its height by 1.25e-9 m; the
# constraint solver's float32 Hessian (mujoco_warp) still resolves the part's rows beside it.
HOOK_ARMATURE_KG = 1e6
# The Newton solver's tolerance relative to the part's inertia. MuJoCo C and mujoco_warp scale
# the solver's stopping test by the inverse trace of the whole inertia matrix, which the hooks'
# armature (4e6 kg) dominates: 1e-8 as given stops it after one iteration or two whatever the
# part's contacts (a box leaning on a wire then chatters against it, 0.1-6x its load);
# ``compile_scene`` sets ``opt.tolerance`` to this times the part's share of that trace (about
# 5e-16: in float32 mujoco_warp then stops early only where the warm start already solves the
# step, else at ``--solver-iterations``).
SOLVER_TOLERANCE = 1e-8
BED_TOUCH_M = 0.5e-3  # a piece whose lowest point is this close to the part's rests on the bed
PEN_SENSORS = ("pen_bed", "pen_hook0", "pen_hook1", "pen_hook2", "pen_hook3")
# Contact sensor parameters: data = force (1 << mjCONDATA_FORCE), reduce = netforce: the net
# force of the bed on the part in the world frame, N (its z the bed's load on the part).
CONTACT_SENSOR_NETFORCE = [1 << 1, 3, 1]
BED_LOAD_SENSOR = "bed_load"
PART_LOAD_SENSOR = "part_load"  # every contact of the part: the bed's and the hooks' together
POWDER_EQ = "powder"
# The powder carrier's mass as a share of the part's: it rides with the part while the weld
# holds (the part 0.1 % heavier in z), touching nothing, and falls away once released. (Gravity
# compensation would need the passive forces the scene switches off.) The weld's rows that hold
# the part (in the plane, its rotation) involve the part alone, so their softness is scaled by
# the part's inertia whatever the carrier weighs.
CARRIER_MASS_SHARE = 1e-3


@dataclass(frozen=True)
class SceneInfo:
    """Ids and sizes of the compiled scene.

    Attributes
    ----------
    part_body, bed_geom : int
        Body id of the part, geom id of the powder bed.
    part_qposadr, part_dofadr : int
        Addresses of the part's free joint in qpos / qvel.
    hook_qposadr, hook_dofadr : int
        Addresses of hook 0's slide joint in qpos / qvel; hooks 1-3 follow it.
    wire_geoms : (8,) int
        Geom ids of the wires (vertical and tip of each hook).
    npieces : int
        Convex pieces of the part.
    bed_pieces : int
        Pieces whose lowest point is within BED_TOUCH_M of the part's: those resting on the
        bed, up to four contacts each (sizes the contact buffers).
    tip_z_m : float
        Height of the tip axes at the start, m.
    wire_radius_m, tip_length_m : float
    part_mass_kg : float
    hook_inertia_kg : float
        A hook's inertia along its slide joint (armature and the hook's mass), kg: the force
        that gives the hooks the drive's acceleration is this times it (``drive.py``).
    hook_weight_n : float
        A hook's weight, N (the drive's force carries it).
    powder_eq : int
        Id of the powder's weld (equality ``POWDER_EQ``), -1 on a plate.
    part_height_m : float
        Height of the part's convex pieces, m.
    rest_load_n : float
        The bed's load under the part at rest, N: the part's weight and, in powder, the
        carrier's (the weld hangs it on the part).
    carrier_weight_n : float
        The powder carrier's weight, N (0 on a plate).
    """

    part_body: int
    bed_geom: int
    part_qposadr: int
    part_dofadr: int
    hook_qposadr: int
    hook_dofadr: int
    wire_geoms: tuple
    npieces: int
    bed_pieces: int
    tip_z_m: float
    wire_radius_m: float
    tip_length_m: float
    part_mass_kg: float
    hook_inertia_kg: float = HOOK_ARMATURE_KG
    hook_weight_n: float = 0.0
    powder_eq: int = -1
    part_height_m: float = 0.0
    rest_load_n: float = 0.0
    carrier_weight_n: float = 0.0

    @property
    def powder(self) -> bool:
        """Whether the part starts held by the powder (``SceneParams.bed`` 'powder')."""
        return self.powder_eq >= 0


def build_spec(pieces, z_min_m: float, plan: PlanParams, scene: SceneParams, sim: SimParams,
               hook_xy=None, hook_yaw=None):
    """Build the MjSpec of one lift.

    Parameters
    ----------
    pieces : list of (verts (k, 3), faces (j, 3))
        Convex pieces of the part in the part frame, m.
    z_min_m : float
        Lowest point of the part, m (the bed's surface).
    plan : PlanParams
        The wire diameter and the outline offset (for the default tip length).
    hook_xy : (4, 2) float, optional
        Nominal hook positions baked into the model (scene.xml); per-world poses override them.
    hook_yaw : (4,) float, optional
        Nominal hook yaws, rad.
    """
    import mujoco

    spec = mujoco.MjSpec()
    spec.modelname = "wiregrasp"
    o = spec.option
    o.timestep = sim.timestep_s
    o.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    o.solver = mujoco.mjtSolver.mjSOL_NEWTON
    o.integrator = mujoco.mjtIntegrator.mjINT_EULER
    o.iterations = sim.solver_iterations
    o.ls_iterations = sim.ls_iterations
    o.tolerance = SOLVER_TOLERANCE  # rescaled to the part's inertia once compiled
    o.impratio = sim.impratio
    # No springs or dampers in this scene: skipping passive forces also saves kernel compiles.
    o.disableflags |= mujoco.mjtDisableBit.mjDSBL_SPRING | mujoco.mjtDisableBit.mjDSBL_DAMPER

    geo = hook_geometry(plan, scene, z_min_m)
    r, tip_len, tip_z = geo.wire_radius_m, geo.tip_length_m, geo.tip_z_m
    solref = [sim.solref_timeconst_s, sim.solref_dampratio]
    solimp = [0.99, 0.999, 0.0005, 0.5, 2.0]
    friction = [scene.friction, 0.005, 0.0001]

    wb = spec.worldbody
    bed = wb.add_geom(name="bed", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.01],
                      pos=[0, 0, z_min_m], rgba=[0.55, 0.5, 0.45, 1])
    bed.contype, bed.conaffinity = BED_BITS

    part = wb.add_body(name="part", pos=[0, 0, 0])
    part.add_freejoint(name="part_free")
    for i, piece in enumerate(pieces):
        v, f = merge_coplanar(*piece, scene.hull_tolerance_mm * 1e-3)
        mesh = spec.add_mesh(name=f"piece{i}")
        mesh.uservert = np.asarray(v, np.float64).ravel().tolist()
        mesh.userface = np.asarray(f, np.int32).ravel().tolist()
        g = part.add_geom(name=f"piece{i}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"piece{i}",
                          rgba=[0.7, 0.7, 0.75, 1])
        g.density = scene.density_kg_m3
        g.contype, g.conaffinity = PART_BITS
        g.gap = scene.contact_gap_mm * 1e-3  # a pair's gap is the sum of its geoms' (part's)

    if hook_xy is None:
        hook_xy = np.zeros((4, 2))
        hook_yaw = np.zeros(4)
    length = scene.wire_length_mm * 1e-3
    for h in range(4):
        yaw = float(hook_yaw[h])
        base = wb.add_body(name=f"hook{h}_base", mocap=True,
                           pos=[float(hook_xy[h][0]), float(hook_xy[h][1]), tip_z],
                           quat=yaw_quat(yaw).tolist())
        b = base.add_body(name=f"hook{h}")
        b.add_joint(name=f"hook{h}_lift", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1],
                    armature=HOOK_ARMATURE_KG)
        for name, fromto in (("wire", [0, 0, 0, 0, 0, length]), ("tip", [0, 0, 0, tip_len, 0, 0])):
            g = b.add_geom(name=f"hook{h}_{name}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                           size=[r, 0, 0], rgba=[0.8, 0.25, 0.15, 1])
            g.fromto = fromto
            g.contype, g.conaffinity = WIRE_BITS
    if scene.bed == "powder":
        _add_powder(spec, pieces, scene, sim)
    # Contact sensors for the MuJoCo C backend (mujoco.rollout returns sensor data, not
    # contacts): the deepest contact of the part with the bed and with each hook (the
    # penetration check), and the bed's and all contacts' net force on the part (the pick-up:
    # the hooks' is their difference). The Warp backends read
    # the contacts themselves and switch sensors off.
    for name, reftype, ref in [("pen_bed", mujoco.mjtObj.mjOBJ_GEOM, "bed")] + [
            (f"pen_hook{h}", mujoco.mjtObj.mjOBJ_BODY, f"hook{h}") for h in range(4)]:
        spec.add_sensor(name=name, type=mujoco.mjtSensor.mjSENS_CONTACT,
                        objtype=mujoco.mjtObj.mjOBJ_BODY, objname="part", reftype=reftype,
                        refname=ref, intprm=CONTACT_SENSOR_MINDIST)
    spec.add_sensor(name=BED_LOAD_SENSOR, type=mujoco.mjtSensor.mjSENS_CONTACT,
                    objtype=mujoco.mjtObj.mjOBJ_BODY, objname="part",
                    reftype=mujoco.mjtObj.mjOBJ_GEOM, refname="bed",
                    intprm=CONTACT_SENSOR_NETFORCE)
    spec.add_sensor(name=PART_LOAD_SENSOR, type=mujoco.mjtSensor.mjSENS_CONTACT,
                    objtype=mujoco.mjtObj.mjOBJ_BODY, objname="part",
                    intprm=CONTACT_SENSOR_NETFORCE)
    for g in spec.geoms:
        g.solref = solref
        g.solimp = solimp
        g.margin = 0.0
        g.friction = friction
    return spec, tip_z, tip_len


def _add_powder(spec, pieces, scene: SceneParams, sim: SimParams) -> None:
    """The powder's hold on the part (module docstring): a light carrier on a vertical slide
    joint, welded to the part in its printed pose."""
    import mujoco

    volume = sum(_hull_volume(v, f) for v, f in pieces)
    mass = max(CARRIER_MASS_SHARE * scene.density_kg_m3 * volume, 1e-9)
    carrier = spec.worldbody.add_body(name="powder", pos=[0, 0, 0], mass=mass,
                                      inertia=[mass * 1e-4] * 3)
    carrier.explicitinertial = True
    carrier.add_joint(name="powder_z", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1])
    # As stiff as the contacts and as damped: the powder yields no more than the bed does.
    spec.add_equality(name=POWDER_EQ, type=mujoco.mjtEq.mjEQ_WELD, name1="part", name2="powder",
                      objtype=mujoco.mjtObj.mjOBJ_BODY, active=True,
                      solref=[sim.solref_timeconst_s, sim.solref_dampratio],
                      solimp=[0.99, 0.999, 0.0005, 0.5, 2.0],
                      # anchor 0, relative pose's quaternion 0: taken from the initial pose,
                      # torque scale 1
                      data=[0.0] * 10 + [1.0, 0.0])


def remove_powder(spec) -> None:
    """Take the powder's weld and its carrier out of ``spec`` (if it has them), for a scene
    stepped in a viewer, where no rule releases the part at its pick-up: it rests bare on the
    bed there."""
    for eq in list(spec.equalities):
        if eq.name == POWDER_EQ:
            spec.delete(eq)
    for body in list(spec.worldbody.bodies):
        if body.name == "powder":
            spec.delete(body)


def _hull_volume(v, f) -> float:
    """Volume of a closed triangle mesh (a convex piece), m^3."""
    v, f = np.asarray(v, np.float64), np.asarray(f, np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return abs(float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum()) / 6.0)


def add_visuals(spec) -> None:
    """Lights and a checkered bed, for a scene that is looked at (scene.xml, the lift video):
    nothing the physics reads."""
    import mujoco

    spec.worldbody.add_light(name="sun", pos=[0, 0, 2], dir=[0.3, 0.3, -1],
                             type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
                             diffuse=[0.8, 0.8, 0.8], specular=[0.1, 0.1, 0.1])
    spec.add_texture(name="bed", type=mujoco.mjtTexture.mjTEXTURE_2D,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=256, height=256,
                     rgb1=[0.62, 0.58, 0.52], rgb2=[0.5, 0.46, 0.41])
    mat = spec.add_material(name="bed", texrepeat=[40, 40], reflectance=0.0)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "bed"
    bed = spec.geom("bed")
    bed.material = "bed"
    bed.size = [1.0, 1.0, 0.01]  # 2 m across, drawn (a plane of size 0 is infinite but bare)


# Time constant of the viewer's velocity servo on each hook (add_viewer_drive), s.
VIEWER_DRIVE_TIMECONST_S = 0.01


def add_viewer_drive(spec, motion) -> None:
    """Make the hooks of ``spec`` lift by themselves, for a scene opened in a viewer.

    The batch prescribes the slide joints' state every step and needs no actuator. A viewer
    steps the model as it is, so each slide joint gets a velocity servo towards the lift speed
    of ``motion`` (a ``drive.LiftMotion``; a bias-only actuator, force = kv (speed - velocity),
    kv = armature / 10 ms: the hooks reach the lift speed within a few hundredths of a second,
    whatever the part weighs, instead of over its ramps) and a joint range that stops it at the
    lift height, as the paper's actuator stops at its upper limit.
    """
    speed_m_s, height_m = motion.lift_speed_m_s, motion.lift_height_m
    import mujoco

    kv = HOOK_ARMATURE_KG / VIEWER_DRIVE_TIMECONST_S
    for h in range(4):
        j = spec.joint(f"hook{h}_lift")
        j.range = [0.0, float(height_m)]
        j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        a = spec.add_actuator(name=f"hook{h}_drive", target=f"hook{h}_lift",
                              trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        a.gainprm[0] = 0.0
        a.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        a.biasprm[:3] = [kv * float(speed_m_s), 0.0, -kv]


def _part_share_of_inertia(mjm) -> float:
    """The part's share of the trace of the inertia matrix at the initial state (``dof_M0``;
    the rest is the hooks' slide joints)."""
    return float(mjm.dof_M0[mjm.dof_bodyid == mjm.body("part").id].sum() / mjm.dof_M0.sum())


def compile_scene(spec, tip_z: float, tip_len: float, npieces: int, wire_radius_m: float,
                  bed_pieces: int = 0, part_height_m: float = 0.0):
    """Compile the spec; returns (MjModel, SceneInfo)."""
    mjm = spec.compile()
    mjm.opt.tolerance = SOLVER_TOLERANCE * _part_share_of_inertia(mjm)
    part = mjm.body("part").id
    jnt = mjm.body_jntadr[part]
    wires = tuple(mjm.geom(f"hook{h}_{n}").id for h in range(4) for n in ("wire", "tip"))
    lifts = [mjm.joint(f"hook{h}_lift").id for h in range(4)]
    qadr, vadr = mjm.jnt_qposadr[lifts], mjm.jnt_dofadr[lifts]
    if not (np.all(np.diff(qadr) == 1) and np.all(np.diff(vadr) == 1)):
        raise ValueError("the hooks' slide joints must be consecutive in qpos and qvel")
    info = SceneInfo(part_body=part, bed_geom=mjm.geom("bed").id,
                     part_qposadr=int(mjm.jnt_qposadr[jnt]), part_dofadr=int(mjm.jnt_dofadr[jnt]),
                     hook_qposadr=int(qadr[0]), hook_dofadr=int(vadr[0]), wire_geoms=wires,
                     npieces=npieces, bed_pieces=bed_pieces, tip_z_m=tip_z,
                     wire_radius_m=wire_radius_m, tip_length_m=tip_len,
                     part_mass_kg=float(mjm.body_subtreemass[part]),
                     hook_inertia_kg=float(mjm.dof_M0[vadr[0]]),
                     hook_weight_n=float(-mjm.opt.gravity[2]
                                         * mjm.body_mass[mjm.dof_bodyid[vadr[0]]]),
                     powder_eq=_equality_id(mjm, POWDER_EQ), part_height_m=part_height_m,
                     **_rest_loads(mjm, part))
    return mjm, info


def _rest_loads(mjm, part: int) -> dict:
    """SceneInfo's ``rest_load_n`` and ``carrier_weight_n``: the bed's load under the part at
    rest (the weight of the part and of the powder's carrier if there is one), the carrier's
    weight, N."""
    import mujoco

    g = -float(mjm.opt.gravity[2])
    carrier = mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_BODY, "powder")
    carried = g * float(mjm.body_mass[carrier]) if carrier >= 0 else 0.0
    return {"rest_load_n": g * float(mjm.body_subtreemass[part]) + carried,
            "carrier_weight_n": carried}


def _equality_id(mjm, name: str) -> int:
    """Id of equality ``name``, -1 if the model has none of that name."""
    import mujoco

    return int(mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_EQUALITY, name))


def build_scene(pieces, z_min_m, plan: PlanParams, scene: SceneParams, sim: SimParams, hook_xy=None,
                hook_yaw=None):
    """Build and compile. Returns (MjModel, SceneInfo, MjSpec)."""
    spec, tip_z, tip_len = build_spec(pieces, z_min_m, plan, scene, sim, hook_xy, hook_yaw)
    bed = sum(float(np.min(np.asarray(v)[:, 2])) <= z_min_m + BED_TOUCH_M for v, _ in pieces)
    z = np.concatenate([np.asarray(v)[:, 2] for v, _ in pieces])
    mjm, info = compile_scene(spec, tip_z, tip_len, len(pieces),
                              plan.wire_radius_m, int(bed), float(z.max() - z.min()))
    return mjm, info, spec


def buffer_sizes(info: SceneInfo, sim: SimParams, scale: int = 1):
    """Contact and constraint buffers per world: (nconmax, njmax).

    Four contacts per piece resting on the bed or one per piece, whichever is more, and 16
    more for the eight wire capsules; 3 constraint rows per contact (elliptic cone, condim 3).
    Measured on the repository's 10 parts (16 grasps x 1 s each, Warp CPU, every 10 steps):
    at most 50 contacts in a world while resting (idler_riser, 16 pieces on the bed: buffer
    80), and on angle_block (1 piece on the bed: buffer 48) 15 with failed worlds parked, 44
    with every world simulated to the end. Tight buffers are faster: mujoco_warp launches many
    kernels over the whole buffer (168 -> 48 contacts per world on angle_block: 1.58x the
    world-steps/s on Warp CPU, same verdicts). ``scale`` doubles them on each rerun after an
    overflow, which is detected and never passes as a success.
    """
    ncon = sim.nconmax or (max(4 * info.bed_pieces, info.npieces) + 16)
    njmax = sim.njmax or 3 * ncon
    return int(ncon * scale), int(njmax * scale)
