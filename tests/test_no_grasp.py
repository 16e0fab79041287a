"""A part without a valid quadruple says which rule removed them, and is a finished result."""

import itertools
import json

import numpy as np
import pytest
import shapes

from wiregrasp_batch.cli import main
from wiregrasp_batch.params import PlanParams
from wiregrasp_batch.planning.plan import plan_part
from wiregrasp_batch.planning.quadruples import explain_no_quadruple, inside_polygon

PARAMS = dict(units="mm", bitmap_size_px=1000)


def plan(tris, **kw):
    return plan_part("shape.stl", tris, PlanParams(**{**PARAMS, **kw}))


def run_cli(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_every_point_convex():
    """A 24-tooth gear at the paper's rule: all 81 samples convex or next to one."""
    p = plan(shapes.gear(), feature_scale_mm=0.0)
    assert p.no_grasp.rule == "convex"
    assert p.no_grasp.message.startswith("every point is convex or next to a convex one (0 of 81")


def test_centroid_outside_the_offset_contour():
    """Two boxes planned as one part: the centre of mass lies midway, 8.5 mm outside the
    outline of the box planned (the larger outline; both are equal, the first is taken)."""
    tris = np.concatenate([shapes.box((0, 0), (30, 20, 10)), shapes.box((50, 0), (30, 20, 10))])
    p = plan(tris, bodies="merged")
    assert np.allclose(p.centroid_m, [0.025, 0.0], atol=1e-9)
    assert not inside_polygon(p.contour_xy_m, p.centroid_m)
    assert p.no_grasp.rule == "centroid_outside"
    assert "8.5" in p.no_grasp.message


def test_no_quadrilateral_contains_the_centroid():
    """A gear toothed on two thirds of its turn, smooth on the rest, at the paper's rule: the
    only usable points lie on the smooth third, an arc of 120 degrees whose hull leaves the
    centre out."""
    p = plan(shapes.gear(toothed=2 / 3), feature_scale_mm=0.0)
    c = p.candidates
    assert c.usable.sum() >= 4
    ang = np.degrees(np.arctan2(*(c.xy_m[c.usable] - p.centroid_m).T[::-1]))
    # the smooth arc runs from 240 to 360 degrees: seen from its middle, all within 180
    assert np.ptp(np.mod(ang - 300 + 180, 360) - 180) < 180
    assert p.no_grasp.rule == "not_enclosed"
    # the default feature scale lets the teeth go: the same gear gets quadruples
    assert len(plan(shapes.gear(toothed=2 / 3)).quadruples) > 0


def _nearest_brute_force(xy, usable, c, g):
    n, best = len(xy), np.inf
    for quad in itertools.combinations(range(n), 4):
        i, j, k, l = quad
        if not usable[list(quad)].all() or min(j - i, k - j, l - k, n - (l - i)) < g:
            continue
        q = xy[list(quad)] - c
        if not inside_polygon(q, [0.0, 0.0]):
            continue
        cr = q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1]
        a2 = cr.sum()
        if a2 == 0:
            continue
        cx = ((q[:, 0] + np.roll(q[:, 0], -1)) * cr).sum() / (3 * a2)
        cy = ((q[:, 1] + np.roll(q[:, 1], -1)) * cr).sum() / (3 * a2)
        best = min(best, float(np.hypot(cx, cy)))
    return best


def test_polygon_centroids_all_too_far():
    """The L with 25 points and a limit of 0.05 % of its diagonal (0.028 mm): quadrilaterals
    contain the centroid, none has its area centroid that close; the nearest distance is the
    brute-force minimum over every quadruple."""
    p = plan(shapes.l_shape(), n_target=24, distance_factor=0.0005)
    ng = p.no_grasp
    assert len(p.quadruples) == 0 and ng.rule == "polygon_centroid_far"
    ref = _nearest_brute_force(p.candidates.xy_m, p.candidates.usable, p.centroid_m, 2)
    assert ng.nearest_mm == pytest.approx(ref * 1e3, rel=1e-9)
    assert ng.limit_mm == pytest.approx(p.max_distance_m * 1e3) and ng.nearest_mm > ng.limit_mm
    assert ng.message == (f"the nearest polygon centroid was {ref * 1e3:.3g} mm from the "
                          f"part's, the limit {p.max_distance_m * 1e3:.3g} mm")
    # with the limit just above that distance the same plan has quadruples
    diag = p.max_distance_m / 0.0005
    wider = plan(shapes.l_shape(), n_target=24, distance_factor=1.01 * ref / diag)
    assert len(wider.quadruples) >= 1 and wider.no_grasp is None


def test_explain_on_points_alone():
    """Four usable points in a square around the centroid: enclosed, polygon centroid at the
    centre (distance 0); a centroid beyond the square is outside the contour."""
    xy = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], float)  # clockwise
    contour = xy * 1.1
    near = explain_no_quadruple(xy, np.ones(4, bool), [0.0, 0.0], contour, -1.0, 1)
    assert near.rule == "polygon_centroid_far" and near.nearest_mm == pytest.approx(0.0)
    outside = explain_no_quadruple(xy, np.ones(4, bool), [2.0, 0.0], contour, 0.1, 1)
    assert outside.rule == "centroid_outside"
    few = explain_no_quadruple(xy, np.array([1, 1, 1, 0], bool), [0.0, 0.0], contour, 0.1, 1)
    assert few.rule == "convex" and "(3 of 4 points usable" in few.message


def test_plan_and_run_without_a_grasp_finish_with_the_reason(tmp_path, capsys):
    stl = shapes.write_binary_stl(tmp_path / "gear.stl", shapes.gear())
    out = tmp_path / "p"
    code, printed, _ = run_cli(capsys, "plan", stl, "--out", out, "--feature-scale-mm", "0")
    doc = json.loads((out / "plan.json").read_text())
    assert code == 0 and doc["no_grasp_rule"] == "convex" and doc["n_quadruples"] == 0
    assert doc["no_grasp_reason"].startswith("every point is convex")
    assert "no grasp: every point is convex" in printed
    out = tmp_path / "r"
    code, printed, err = run_cli(capsys, "run", stl, "--out", out, "--feature-scale-mm", "0",
                                 "--backend", "mujoco")
    assert code == 3 and err == ""  # finished, with no grasp to send
    assert json.loads((out / "plan.json").read_text())["no_grasp_rule"] == "convex"
    res = json.loads((out / "results.json").read_text())
    s = res["summary"]
    assert s["n_combinations"] == 0 and s["n_success"] == 0 and res["combinations"] == []
    assert s["no_grasp_reason"] == doc["no_grasp_reason"]
    assert (out / "combinations.csv").read_text().count("\n") == 1  # the header
    assert "no grasp: every point is convex" in printed
    assert res["best"] is None and res["no_best"]["reason"].startswith("no valid quadruple: ")
