"""A lift you can watch: scene.xml lifts itself in a viewer, and `replay` / `run --video` render a
grasp's lift into an MP4 with its failure marked (skipped where no offscreen OpenGL exists)."""

import json

import numpy as np
import pytest
from helpers import SHORT_ARGS, assert_error_line, known_placements, run_cli, write_box

mujoco = pytest.importorskip("mujoco")


@pytest.fixture(scope="module")
def validated(tmp_path_factory):
    """`validate` of the box's three known grasps (0 lifted level, 1 all on one side, 2 tips
    outward: never picked up), 0.3 s lifts on MuJoCo C."""
    import contextlib
    import io

    from wiregrasp_batch.cli import main

    d = tmp_path_factory.mktemp("replay")
    stl = write_box(d)
    xy, dirs = known_placements()
    grasps = [[{"x_m": float(p[0]), "y_m": float(p[1]), "dir": [float(u[0]), float(u[1])]}
               for p, u in zip(g, gd, strict=True)] for g, gd in zip(xy, dirs, strict=True)]
    (d / "g.json").write_text(json.dumps(grasps))
    out = d / "o"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["validate", stl, "--grasps", str(d / "g.json"), "--out", str(out),
                     "--backend", "mujoco", "--trials", "0", "--quiet", *SHORT_ARGS]) == 0
    return out


def test_scene_xml_lifts_the_part_by_itself(validated):
    """The stock viewer steps scene.xml as it is: the hooks' drive lifts them at the lift speed
    and the shown grasp (the one that succeeds) carries the part up with them."""
    m = mujoco.MjModel.from_xml_path(str(validated / "scene.xml"))
    d = mujoco.MjData(m)
    assert m.nu == 4  # a drive per hook
    lifts = [m.joint(f"hook{h}_lift").id for h in range(4)]
    qa = m.jnt_qposadr[m.body("part").jntadr[0]]
    z0 = float(d.qpos[qa + 2])
    while d.time < 0.4:
        mujoco.mj_step(m, d)
    hooks = d.qpos[m.jnt_qposadr[lifts]]
    assert np.allclose(hooks, 0.1 * d.time, atol=2e-3)  # 100 mm/s, a few ms of spin-up
    assert np.allclose(d.qvel[m.jnt_dofadr[lifts]], 0.1, atol=1e-4)
    assert d.qpos[qa + 2] - z0 > 0.03  # carried up with them


def render_or_skip():
    from wiregrasp_batch.reporting.replay import gl_available

    why = gl_available()
    if why is not None:
        pytest.skip(why)


def frames(path):
    import cv2

    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, f = cap.read()
        if not ok:
            return out
        out.append(f)


def red_caption(frame) -> bool:
    """Whether the caption (top left) is drawn in red: the failure marked."""
    box = frame[8:36, 10:320].astype(int)  # BGR
    return bool(((box[..., 2] > 150) & (box[..., 1] < 100) & (box[..., 0] < 100)).sum() > 30)


def test_replay_writes_a_playable_video_with_the_failure_marked(validated, capsys):
    """An H.264 video (what browsers play; the codec read back from the file), 1280 x 720,
    one frame per 1/20 s."""
    render_or_skip()
    from wiregrasp_batch.reporting.replay import video_codec

    code, out, err = run_cli(capsys, "replay", validated, "--grasp", "2", "--seconds", "0.3",
                             "--fps", "20")
    assert code == 0, err
    video = validated / "lift_grasp_2.mp4"
    assert f"wrote {video}: grasp 2 (fall)" in out
    assert video_codec(str(video)) == "h264"
    f = frames(video)
    assert len(f) == 6 and f[0].shape == (720, 1280, 3)
    doc = json.loads((validated / "results.json").read_text())
    t_fail = next(c["t_fail_s"] for c in doc["combinations"] if c["grasp"] == 2)
    assert 0.1 < t_fail < 0.25  # the hooks rose past the slack and the part stayed
    assert not red_caption(f[0]) and red_caption(f[-1])


def test_replay_names_what_is_wrong_in_one_line(validated, tmp_path, capsys):
    code, _, err = run_cli(capsys, "replay", tmp_path)
    assert_error_line(code, err, tmp_path,
                      "no results.json here (a run or validate --out folder)")
    render_or_skip()
    code, _, err = run_cli(capsys, "replay", validated, "--grasp", "7")
    said = assert_error_line(code, err, validated / "results.json")
    assert said.startswith("results.json holds no grasp 7")
    # 0.05 s at 10 fps is no frame at all: refused, nothing written
    code, _, err = run_cli(capsys, "replay", validated, "--grasp", "1", "--seconds", "0.05",
                           "--fps", "10")
    said = assert_error_line(code, err, validated / "results.json")
    assert said.startswith("--seconds 0.05 at --fps 10 gives 0 frame(s): a video needs 2")
    assert not (validated / "lift_grasp_1.mp4").exists()


def test_the_video_draws_the_part_s_real_mesh():
    """A ring's one convex 'piece' is its hull: the rendered scene shows the ring (its mesh,
    a visual geom that weighs nothing) and hides the piece, unless asked for; the piece's
    triangles are wound outward. The physics is the same (the model's masses)."""
    import shapes

    from wiregrasp_batch.params import PlanParams, SceneParams, SimParams
    from wiregrasp_batch.physics.scene import build_spec
    from wiregrasp_batch.planning.part import make_part
    from wiregrasp_batch.reporting.replay import PIECES_GROUP, add_part_mesh, outward_faces

    part = make_part(shapes.ring(20.0, 12.0, 6.0), "mm", "as-is")
    hull = part.trimesh().convex_hull
    faces = np.asarray(hull.faces)[:, [0, 2, 1]]  # every triangle wound inward
    fixed = outward_faces(hull.vertices, faces)
    assert (fixed == np.asarray(hull.faces)).all()
    pieces = [(np.asarray(hull.vertices), faces.astype(np.int32))]
    masses = []
    for show in (None, False, True):
        spec = build_spec(pieces, 0.0, PlanParams(), SceneParams(), SimParams())[0]
        if show is not None:
            add_part_mesh(spec, part, show)
        m = spec.compile()
        masses.append(float(m.body_mass[m.body("part").id]))
        if show is None:
            continue
        shape = m.geom("part_shape")
        assert (shape.contype, shape.conaffinity, shape.group) == (0, 0, 0)
        assert m.mesh("part_shape").facenum == len(part.faces)
        assert m.geom("piece0").group == (0 if show else PIECES_GROUP)
    assert masses[1] == masses[0] == masses[2]


def test_run_video_renders_the_grasp_to_send(tmp_path, capsys):
    render_or_skip()
    stl = write_box(tmp_path)
    code, out, err = run_cli(capsys, "run", stl, "--out", tmp_path / "o", "--backend", "mujoco",
                             "--max-combinations", "2", "--trials", "0", "--quiet", "--video",
                             *SHORT_ARGS)
    assert code == 0, err
    best = json.loads((tmp_path / "o" / "results.json").read_text())["best"]["grasp"]
    video = tmp_path / "o" / f"lift_grasp_{best}.mp4"
    assert f"wrote {video} (grasp {best}, success" in out
    assert len(frames(video)) >= 5


def test_run_video_of_a_copy_shows_the_lift_it_was_given(tmp_path, capsys):
    """A file of a box and its copy: each body's video is rendered, the copy's on the first
    body's convex pieces moved onto it (the lift its verdicts come from), so the run
    decomposes the box once and never the copy."""
    import shapes

    render_or_skip()
    box = shapes.box((0, 0), (30, 20, 10))
    stl = shapes.write_binary_stl(tmp_path / "two.stl", np.concatenate([box, box + [60, 0, 0]]))
    cache = tmp_path / "cache"
    code, out, err = run_cli(capsys, "run", stl, "--out", tmp_path / "o", "--backend", "mujoco",
                             "--max-combinations", "2", "--trials", "0", "--quiet", "--video",
                             "--cache-dir", cache, *SHORT_ARGS)
    assert code == 0, err
    for body in ("body_0", "body_1"):
        best = json.loads((tmp_path / "o" / body / "results.json").read_text())["best"]["grasp"]
        video = tmp_path / "o" / body / f"lift_grasp_{best}.mp4"
        assert f"wrote {video} (grasp {best}, success" in out
        assert len(frames(video)) >= 5
    assert len(list((cache / "coacd").iterdir())) == 1
    code, out, err = run_cli(capsys, "replay", tmp_path / "o" / "body_1", "--seconds", "0.2",
                             "--cache-dir", cache)
    assert code == 0, err
    assert len(list((cache / "coacd").iterdir())) == 1
