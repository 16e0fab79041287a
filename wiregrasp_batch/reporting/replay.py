"""A grasp's lift you can watch: rendered offscreen into a video, the moment of failure marked.

The lift is traced on MuJoCo C step by step (``physics/trace.py``, the hooks driven as in every
backend), then every frame's state is posed and rendered by ``mujoco.Renderer`` with a camera that
follows the part, and written as an MP4 by OpenCV (its wheels carry the codec). Rendering needs
an OpenGL context without a screen: EGL (set ``MUJOCO_GL=egl``, the default here when unset) or
OSMesa (``MUJOCO_GL=osmesa``); :func:`gl_available` says whether one works.
"""

from __future__ import annotations

import os

import numpy as np

from wiregrasp_batch.physics.trace import trace_mujoco
from wiregrasp_batch.planning.hooks import mocap_pose


def _gl_backend() -> str:
    os.environ.setdefault("MUJOCO_GL", "egl")
    return os.environ["MUJOCO_GL"]


def gl_available() -> str | None:
    """None if offscreen rendering works here, else why not (one line)."""
    backend = _gl_backend()
    try:
        import mujoco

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


def render_lift(mjm, info, hook_xy, hook_yaw, vp, seconds: float, path: str, *, verdict=None,
                t_fail_s=None, fps: float = 30.0, size=(640, 480)) -> dict:
    """Trace and render one grasp's lift into the MP4 file ``path``.

    Parameters
    ----------
    mjm, info : the scene (``scene.build_scene``) and its ``SceneInfo``.
    hook_xy : (4, 2) float
        Hook positions, m; ``hook_yaw`` (4,) their yaws, rad.
    vp : verdicts.VerdictParams
    seconds : float
        Simulated seconds to show, s.
    verdict, t_fail_s : str, float, optional
        The grasp's verdict and failure time (s): frames from the failure on carry it in red.

    Returns
    -------
    dict
        ``path``, ``frames``, ``seconds``, ``fps``.
    """
    import cv2
    import mujoco

    _gl_backend()
    dt = float(mjm.opt.timestep)
    nstep = max(1, int(round(seconds / dt)))
    every = frame_steps(nstep, dt, fps)
    tr = trace_mujoco(mjm, info, hook_xy, hook_yaw, vp, nstep, every=every)
    d = mujoco.MjData(mjm)
    pos, quat = mocap_pose(np.asarray(hook_xy)[None], np.asarray(hook_yaw)[None], info.tip_z_m)
    d.mocap_pos[:], d.mocap_quat[:] = pos[0], quat[0]
    qa, ha = info.part_qposadr, info.hook_qposadr
    width, height = size
    cam = mujoco.MjvCamera()
    cam.azimuth, cam.elevation = 135.0, -25.0
    geoms = mjm.geom_bodyid == info.part_body
    cam.distance = float(4.0 * np.max(mjm.geom_rbound[geoms]) + 0.05)
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    if not writer.isOpened():
        raise OSError(f"{path}: OpenCV cannot write an MP4 video here")
    try:
        with mujoco.Renderer(mjm, height, width) as r:
            for k in range(len(tr.t)):
                d.qpos[qa:qa + 3], d.qpos[qa + 3:qa + 7] = tr.pos[k], tr.quat[k]
                d.qpos[ha:ha + 4] = tr.hook_z[k]
                mujoco.mj_forward(mjm, d)
                cam.lookat[:] = tr.pos[k] + mjm.body_ipos[info.part_body]
                r.update_scene(d, camera=cam)
                img = np.ascontiguousarray(r.render()[:, :, ::-1])  # RGB -> BGR
                _caption(img, tr.t[k], verdict, t_fail_s)
                writer.write(img)
    finally:
        writer.release()
    return {"path": path, "frames": len(tr.t), "seconds": float(nstep * dt), "fps": fps}


def _caption(img, t_s: float, verdict, t_fail_s) -> None:
    """Time and verdict in the top left; red from the failure on."""
    import cv2

    failed = verdict not in (None, "success") and t_fail_s is not None and t_s >= t_fail_s
    text = f"t {t_s:5.2f} s"
    if verdict is not None:
        text += f"   {verdict}" + (f" at {t_fail_s:.3f} s" if failed else "")
    color = (40, 40, 230) if failed else (250, 250, 250)
    cv2.putText(img, text, (12, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 0, 0), 4, cv2.LINE_AA)
    cv2.putText(img, text, (12, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.7, color, 2, cv2.LINE_AA)

