"""A grasp's lift you can watch: rendered offscreen into a video, the moment of failure marked.

The lift is traced on MuJoCo C step by step (``physics/trace.py``, the hooks driven as in every
backend), then every frame's state is posed and rendered by ``mujoco.Renderer`` with a camera that
follows the part, and encoded in H.264 (yuv420p, what browsers play) by the ffmpeg that the
imageio-ffmpeg wheel carries. The part is drawn from its real mesh, its triangles wound
outward; the convex pieces the physics collides are hidden (``pieces``: drawn, translucent,
over it). Rendering needs an OpenGL context without a screen: EGL (``MUJOCO_GL=egl``, which
importing the package sets when unset, before MuJoCo picks its backend) or OSMesa
(``MUJOCO_GL=osmesa``); :func:`gl_available` says whether one works.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import tempfile

import cv2
import mujoco
import numpy as np
import trimesh

from wiregrasp_batch.files import copy_atomic, output_path
from wiregrasp_batch.params import Config, PlanParams, SceneParams, SimParams, TrialParams
from wiregrasp_batch.physics.scene import add_visuals
from wiregrasp_batch.physics.trace import trace_mujoco
from wiregrasp_batch.physics.types import Lift
from wiregrasp_batch.physics.validate import build_part_scene
from wiregrasp_batch.pipeline import (
    body_part,
    copy_motion,
    plan_body,
    split_bodies,
    true_pieces,
    whole_part,
)
from wiregrasp_batch.planning.copies import move_part
from wiregrasp_batch.planning.hooks import HookPoses, mocap_pose
from wiregrasp_batch.reporting.recorded import read_results


def _gl_backend() -> str:
    os.environ.setdefault("MUJOCO_GL", "egl")  # the package sets it too, before mujoco loads
    return os.environ["MUJOCO_GL"]


@functools.cache
def gl_available() -> str | None:
    """None if offscreen rendering works here, else why not (one line). Tried once a process:
    a failed OpenGL start must not be tried again."""
    backend = _gl_backend()
    try:
        from mujoco.rendering.classic import gl_context

        chosen = getattr(gl_context, "_MUJOCO_GL", backend)
        if chosen != backend.lower().strip():
            return (f"no OpenGL for offscreen rendering: MuJoCo was imported before MUJOCO_GL="
                    f"{backend} was set (it chose {chosen or 'glfw'}); set it before importing "
                    f"mujoco")

        m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='.1'/></worldbody>"
                                           "</mujoco>")
        with mujoco.Renderer(m, 16, 16) as r:
            r.update_scene(mujoco.MjData(m))
            r.render()
    except Exception as e:  # noqa: BLE001 - any GL failure means: no video here
        msg = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
        return f"no OpenGL for offscreen rendering (MUJOCO_GL={backend}): {msg}"
    return None


def frame_steps(nstep: int, timestep_s: float, fps: float) -> int:
    """Physics steps between two frames of a real-time video at ``fps``."""
    return max(1, int(round(1.0 / (fps * timestep_s))))


MIN_FRAMES = 2
"""Fewest frames a video has: one frame shows no motion (and some players refuse it)."""

VIDEO_SIZE = (1280, 720)
"""Width and height of a lift's video, px (multiples of 16, as H.264's macroblocks)."""

PIECES_GROUP = 3
"""Geom group of the convex pieces in a rendered scene: hidden (MuJoCo draws groups 0-2)."""


def outward_faces(vertices, faces) -> np.ndarray:
    """(m, 3) int32: a convex piece's triangles each wound so that its normal points away from
    the piece's centre (the hulls' own order is not consistent), as a renderer shades them."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64).copy()
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    inward = np.einsum("ij,ij->i", n, (a + b + c) / 3.0 - v.mean(axis=0)) < 0
    f[inward] = f[inward][:, [0, 2, 1]]
    return f.astype(np.int32)


def add_part_mesh(spec, part, show_pieces: bool = False) -> None:
    """Draw ``part`` (``planning.part.Part``) from its real mesh in the scene ``spec``: one
    geom on the part's body that neither collides nor weighs anything, its triangles wound
    outward (``trimesh.repair.fix_normals``); the convex pieces hidden in group
    :data:`PIECES_GROUP`, or with ``show_pieces`` drawn translucent over it, wound outward
    too. The physics is unchanged."""
    mesh = part.trimesh()
    trimesh.repair.fix_normals(mesh)
    body = spec.body("part")
    for g in body.geoms:
        m = spec.mesh(g.meshname)
        v = np.asarray(m.uservert, np.float64).reshape(-1, 3)
        m.userface = outward_faces(v, np.asarray(m.userface).reshape(-1, 3)).ravel().tolist()
        if show_pieces:
            g.rgba = [0.35, 0.55, 0.85, 0.35]
        else:
            g.group = PIECES_GROUP
    shape = spec.add_mesh(name="part_shape")
    shape.uservert = np.asarray(mesh.vertices, np.float64).ravel().tolist()
    shape.userface = np.asarray(mesh.faces, np.int32).ravel().tolist()
    shape.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL  # any surface, closed or not
    g = body.add_geom(name="part_shape", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="part_shape",
                      rgba=[0.72, 0.72, 0.76, 1.0])
    g.contype = g.conaffinity = 0
    g.density = 0.0
    g.group = 0


def render_lift(lift: Lift, hook_xy, hook_yaw, seconds: float, path: str, *, verdict=None,
                t_fail_s=None, fps: float = 30.0, size=VIDEO_SIZE) -> dict:
    """Trace and render one grasp's lift into the H.264 MP4 file ``path``.

    Parameters
    ----------
    lift : physics.types.Lift
        The scene (``scene.build_scene``, drawn: :func:`add_part_mesh`), its ``SceneInfo``,
        the hooks' motion and the rules.
    hook_xy : (4, 2) float
        Hook positions, m; ``hook_yaw`` (4,) their yaws, rad.
    seconds : float
        Simulated seconds to show, s.
    verdict, t_fail_s : str, float, optional
        The grasp's verdict and failure time (s): frames from the failure on carry it in red.
    size : (int, int)
        Width and height, px (even).

    Returns
    -------
    dict
        ``path``, ``frames``, ``seconds``, ``fps``.

    Raises
    ------
    ValueError
        ``seconds`` at ``fps`` give fewer than :data:`MIN_FRAMES` frames (said before any
        work).
    """
    _gl_backend()
    mjm, info = lift.mjm, lift.info
    dt = float(mjm.opt.timestep)
    nstep = max(1, int(round(seconds / dt)))
    every = frame_steps(nstep, dt, fps)
    if nstep // every < MIN_FRAMES:
        raise ValueError(f"--seconds {seconds:g} at --fps {fps:g} gives {nstep // every} "
                         f"frame(s): a video needs {MIN_FRAMES} at least (--seconds "
                         f"{MIN_FRAMES / fps:g} or more)")
    tr = trace_mujoco(lift, hook_xy, hook_yaw, nstep, every=every)
    d = mujoco.MjData(mjm)
    pos, quat = mocap_pose(np.asarray(hook_xy)[None], np.asarray(hook_yaw)[None], info.tip_z_m)
    d.mocap_pos[:], d.mocap_quat[:] = pos[0], quat[0]
    qa, ha = info.part_qposadr, info.hook_qposadr
    width, height = size
    mjm.vis.global_.offwidth = max(int(mjm.vis.global_.offwidth), width)
    mjm.vis.global_.offheight = max(int(mjm.vis.global_.offheight), height)
    cam = mujoco.MjvCamera()
    cam.azimuth, cam.elevation = 135.0, -25.0
    geoms = mjm.geom_bodyid == info.part_body
    cam.distance = float(4.0 * np.max(mjm.geom_rbound[geoms]) + 0.05)
    # in the video's own folder: nothing made elsewhere, above it or in the system's
    tmp = tempfile.TemporaryDirectory(prefix=".wiregrasp-video-",
                                      dir=os.path.dirname(os.path.abspath(path)))
    encoded = os.path.join(tmp.name, "lift.mp4")  # then copied as files.write_atomic writes
    import imageio_ffmpeg  # where a video is made: every other command runs without it

    writer = imageio_ffmpeg.write_frames(
        encoded, (width, height), fps=fps, codec="libx264", pix_fmt_in="rgb24",
        pix_fmt_out="yuv420p", quality=None, bitrate=None, macro_block_size=16,
        ffmpeg_log_level="error", output_params=["-crf", "20", "-movflags", "+faststart"])
    try:
        writer.send(None)  # starts ffmpeg
        with mujoco.Renderer(mjm, height, width) as r:
            for k in range(len(tr.t)):
                d.qpos[qa:qa + 3], d.qpos[qa + 3:qa + 7] = tr.pos[k], tr.quat[k]
                d.qpos[ha:ha + 4] = tr.hook_z[k]
                mujoco.mj_forward(mjm, d)
                cam.lookat[:] = tr.pos[k] + mjm.body_ipos[info.part_body]
                cam.lookat[2] -= 0.5 * min(tr.pos[k][2] - tr.pos[0][2], cam.distance)
                r.update_scene(d, camera=cam)
                img = np.ascontiguousarray(r.render())  # RGB
                _caption(img, tr.t[k], verdict, t_fail_s)
                writer.send(img.tobytes())
        writer.close()
        copy_atomic(encoded, path)
    except (OSError, RuntimeError) as e:
        raise OSError(f"{path}: the video could not be encoded ({e})") from e
    finally:
        writer.close()
        tmp.cleanup()
    return {"path": path, "frames": len(tr.t), "seconds": float(nstep * dt), "fps": fps}


def video_codec(path: str) -> str:
    """The codec of a video's first stream as ffmpeg names it ('h264', ...)."""
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(path)
    try:
        return str(next(reader)["codec"])
    finally:
        reader.close()


def _caption(img, t_s: float, verdict, t_fail_s) -> None:
    """Time and verdict in the top left of an RGB frame; red from the failure on."""
    failed = verdict not in (None, "success") and t_fail_s is not None and t_s >= t_fail_s
    text = f"t {t_s:5.2f} s"
    if verdict is not None:
        text += f"   {verdict}" + (f" at {t_fail_s:.3f} s" if failed else "")
    color = (230, 40, 40) if failed else (250, 250, 250)
    cv2.putText(img, text, (12, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 0, 0), 4, cv2.LINE_AA)
    cv2.putText(img, text, (12, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.7, color, 2, cv2.LINE_AA)



def config_from_dict(d: dict):
    """The Config a results.json's ``params`` records (fields it lacks: their defaults)."""
    def make(cls, values):
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in (values or {}).items() if k in names})

    return Config(plan=make(PlanParams, d.get("plan")), scene=make(SceneParams, d.get("scene")),
                  sim=make(SimParams, d.get("sim")), trials=make(TrialParams, d.get("trials")))


def chosen_grasp(doc: dict, grasp: int | None) -> dict:
    """The combination of results.json ``doc`` to replay: grasp number ``grasp``, else the
    grasp to send (``best``), else the first combination. ValueError if there is none."""
    combos = doc.get("combinations") or []
    if not combos:
        raise ValueError("results.json holds no combination to replay")
    if grasp is None:
        best = doc.get("best")
        grasp = best["grasp"] if best else combos[0]["grasp"]
    for c in combos:
        if c["grasp"] == grasp:
            return c
    raise ValueError(f"results.json holds no grasp {grasp} (its grasps: "
                     f"{combos[0]['grasp']}..{combos[-1]['grasp']}, {len(combos)} of them)")


def replay(run_dir: str, grasp: int | None = None, out: str | None = None,
           seconds: float | None = None, fps: float = 30.0, cache_dir=None,
           show_pieces: bool = False) -> dict:
    """Render a grasp of a `run` or `validate` output folder (its results.json) into an MP4.

    The part is read again from the STL that results.json names (with its body, for a file of
    several), at the run's parameters (:func:`lifted_part`); then :func:`render_grasp`.
    """
    doc, config = read_results(run_dir)  # every field it uses checked: nothing taken unseen
    chosen_grasp(doc, grasp)  # a grasp it does not hold is said before any work
    part, pieces = lifted_part(doc, config, cache_dir)
    return render_grasp(part, pieces, doc, run_dir, grasp, out, seconds, fps, show_pieces)


def lifted_part(doc: dict, config: Config, cache_dir=None):
    """The part and convex pieces that results.json ``doc``'s grasps were lifted on, from the
    STL it names at ``config``: the whole file (``pipeline.whole_part``) or its body; for a
    copy, the body it copies moved onto it, pieces too, as ``run`` validates a copy. The pieces
    are CoACD's made true at the bed and the hooks as the run made them (at the plan's
    candidate points, or at the given grasps' hooks), from the caches where the run left them.
    Returns (Part, pieces)."""
    path = doc["part"]
    if doc.get("body"):
        bodies = split_bodies(path, config)
        body = next((b for b in bodies if b.index == doc["body"]["index"]), None)
        if body is None:
            raise ValueError(f"{path} no longer holds body {doc['body']['index']}")
    else:
        body = whole_part(path, config)
    first = body if body.copy_of is None else bodies[body.copy_of]
    part = body_part(first, config)
    pieces = true_pieces(part, config, cache_dir, **_checked(doc, first, config))
    if first is body:
        return part, pieces
    m = copy_motion(body, part)
    return move_part(part, m), [(m.apply(v), f) for v, f in pieces]


def _checked(doc: dict, body, config: Config) -> dict:
    """What the run checked its pieces' hooks at: its plan (``run``), or the grasps it was
    given (``validate``: every grasp of its subset, lifted or not, in their file's order)."""
    grasps = list(doc.get("combinations") or []) + list(doc.get("not_lifted") or [])
    if any(g.get("indices") is not None for g in grasps):
        return {"plan": plan_body(body, config)}
    grasps.sort(key=lambda g: g["grasp"])
    xy = np.array([[[h["x_m"], h["y_m"]] for h in g["hooks"]] for g in grasps]).reshape(-1, 4, 2)
    yaw = np.array([[h["yaw_rad"] for h in g["hooks"]] for g in grasps]).reshape(-1, 4)
    return {"poses": HookPoses(xy, yaw)}


def render_grasp(part, pieces, doc: dict, run_dir: str, grasp: int | None = None,
                 out: str | None = None, seconds: float | None = None,
                 fps: float = 30.0, show_pieces: bool = False) -> dict:
    """Render grasp ``grasp`` of results.json ``doc`` (:func:`chosen_grasp`) lifted on
    ``part`` with its convex ``pieces`` (as validated) at the run's parameters into ``out``
    (default ``run_dir``/lift_grasp_N.mp4); its hooks are results.json's. ``seconds`` defaults
    to the grasp's decision time plus 1 s (the whole lift at most). The part is drawn from its
    mesh, the pieces over it with ``show_pieces`` (:func:`add_part_mesh`). Returns
    :func:`render_lift`'s dict with the grasp's number and verdict.
    """
    config = config_from_dict(doc.get("params") or {})
    combo = chosen_grasp(doc, grasp)
    xy = np.array([[h["x_m"], h["y_m"]] for h in combo["hooks"]])
    yaw = np.array([h["yaw_rad"] for h in combo["hooks"]])
    poses = HookPoses(xy_m=xy[None], yaw_rad=yaw[None])
    _, info, spec = build_part_scene(part, pieces, poses, config)
    add_visuals(spec)
    add_part_mesh(spec, part, show_pieces)
    mjm = spec.compile()  # the same physics, lit, on a checkered bed, the part as it is
    lift = Lift.of(config, mjm, info)
    t_end = config.sim.nstep * config.sim.timestep_s
    if seconds is None:
        seconds = min(t_end, float(combo.get("t_decided_s") or t_end) + 1.0)
    out = out or output_path(run_dir, f"lift_grasp_{int(combo['grasp'])}.mp4")
    r = render_lift(lift, xy, yaw, seconds, out, verdict=combo["verdict"],
                    t_fail_s=combo.get("t_fail_s"), fps=fps)
    return {**r, "grasp": combo["grasp"], "verdict": combo["verdict"]}
