"""The pictures a user reads: the part drawn from its real mesh (a ring's hole stays round even
where a convex piece covers it), the hooks numbered as the table, a scale bar of a round
length, and candidate numbers that thin out where the points crowd."""

import types

import numpy as np
import pytest
import shapes

pytest.importorskip("mujoco")

from wiregrasp_batch.params import PlanParams, SceneParams, SimParams  # noqa: E402
from wiregrasp_batch.physics.scene import build_scene  # noqa: E402
from wiregrasp_batch.planning.hooks import HookPoses  # noqa: E402
from wiregrasp_batch.planning.part import make_part  # noqa: E402
from wiregrasp_batch.reporting import figures  # noqa: E402


@pytest.mark.parametrize("width,bar", [(100.0, 20.0), (40.0, 10.0), (3.0, 0.5), (8.0, 2.0),
                                       (400.0, 100.0)])
def test_the_scale_bar_is_a_round_quarter_of_the_view(width, bar):
    assert figures.scale_bar_mm(width) == pytest.approx(bar)


def test_candidate_numbers_thin_out_where_the_points_crowd():
    """81 points on a circle: 100 px across they lie 7.8 px apart, so a 22 px label goes on
    every 3rd; 1000 px across, on every one."""
    t = np.linspace(0, 2 * np.pi, 81, endpoint=False)
    circle = np.stack([np.cos(t), np.sin(t)], axis=1)
    assert figures.label_step(100 * circle, 22.0) == 3
    assert figures.label_step(1000 * circle, 22.0) == 1


def _ring_figure():
    """A 40 mm ring (12 mm hole) whose one 'convex piece' is its whole hull (a 40 mm box):
    the grasp figure of four hooks around it, at 1000 px. Returns (image, ring, frame of the
    top view, hooks)."""
    part = make_part(shapes.ring(20.0, 12.0, 6.0), "mm", "as-is")
    hull = part.trimesh().convex_hull
    pieces = [(np.asarray(hull.vertices), np.asarray(hull.faces, np.int32))]
    mjm, info, _ = build_scene(pieces, float(part.bounds_m[0, 2]), PlanParams(), SceneParams(),
                               SimParams())
    r = 21.5e-3
    xy = np.array([[r, 0.0], [0.0, r], [-r, 0.0], [0.0, -r]])
    yaw = np.array([np.pi, -np.pi / 2, 0.0, np.pi / 2])  # inward
    result = types.SimpleNamespace(code=np.zeros(1, np.int32), max_tilt_rad=np.zeros(1),
                                   max_slip_m=np.zeros(1))
    val = types.SimpleNamespace(info=info, mjm=mjm, result=result,
                                poses=HookPoses(xy_m=xy[None], yaw_rad=yaw[None]))
    img = figures.grasp_figure(val, 0, part, size_px=1000)
    return img, part, info, xy


def test_the_grasp_figure_draws_the_real_part_and_numbers_the_hooks():
    img, part, info, xy = _ring_figure()
    band = img.shape[0] - 500
    top = img[band:, :500]
    tris = part.vertices[part.faces]
    tip_end = xy + 4.5e-3 * np.array([[-1, 0], [0, -1], [1, 0], [0, 1]])
    pts = np.concatenate([tris.reshape(-1, 3)[:, :2], xy, tip_end])
    f = figures._view_frame(pts.min(axis=0), pts.max(axis=0), 500)
    is_part = np.all(top == figures._PART, axis=-1)
    # the hole is empty though the piece (the hull) covers it, the ring is drawn
    centre = f.to_px(np.zeros((1, 2)))[0].round().astype(int)
    assert not is_part[centre[1] - 5:centre[1] + 5, centre[0] - 5:centre[0] + 5].any()
    on_ring = f.to_px(np.array([[16e-3, 0.0]]))[0].round().astype(int)
    assert is_part[on_ring[1], on_ring[0]]
    area_px = is_part.sum() / f.scale_px_per_m ** 2
    assert area_px == pytest.approx(np.pi * (20e-3 ** 2 - 12e-3 ** 2), rel=0.08)
    # each hook's number sits beside it, outside the ring, in the hooks' colour
    is_hook = np.all(top == figures._HOOK, axis=-1)
    for h, p in enumerate(xy):
        q = f.to_px((p + 14.0 / f.scale_px_per_m * p / np.linalg.norm(p))[None])[0]
        c, r = q.round().astype(int)
        assert is_hook[r - 8:r + 9, c - 8:c + 9].sum() > 10, h
