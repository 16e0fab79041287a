"""Outline features narrower than the feature scale are ignored when classifying points: a gear
gets grasps, shapes without small features keep every answer, scale 0 is the paper's rule."""

import dataclasses
import os

import numpy as np
import pytest
import shapes

from wiregrasp_batch.params import Config, PlanParams, SimParams
from wiregrasp_batch.planning.contour import CONVEX, classify, classify_at_scale
from wiregrasp_batch.planning.plan import plan_part

PARAMS = PlanParams(units="mm", bitmap_size_px=1000)
SCENE_PARTS = os.path.join(os.path.dirname(__file__), "..", "scenes", "parts")


def plan(tris, **kw):
    return plan_part("shape.stl", tris, dataclasses.replace(PARAMS, **kw))


def test_default_scale_is_the_default_tip_length():
    assert PlanParams().feature_scale_m == pytest.approx(4.5e-3)
    assert PlanParams(clearance_mm=2.1).feature_scale_m == pytest.approx(5.5e-3)
    assert PlanParams(feature_scale_mm=0).feature_scale_m == 0.0


def test_gear_gets_quadruples_at_the_default_scale_and_none_at_zero():
    """24 teeth 3.4 mm deep (below the 4.5 mm tip): at the paper's rule every sample is convex
    or next to a convex one; at the default scale the teeth are ignored, the hooks keep the real
    contour's positions and directions."""
    tris = shapes.gear(teeth=24, r_tip=19.5, depth=3.4)
    paper = plan(tris, feature_scale_mm=0.0)
    new = plan(tris)
    assert paper.candidates.usable.sum() == 0 and len(paper.quadruples) == 0
    assert paper.no_grasp.rule == "convex"
    assert new.candidates.usable.sum() >= 60 and len(new.quadruples) > 1000
    assert new.no_grasp is None
    # only classes change: positions, directions and turning angles are the real contour's
    for name in ("xy_m", "dir_xy", "turn_deg"):
        assert np.array_equal(getattr(new.candidates, name), getattr(paper.candidates, name))
    assert np.array_equal(new.candidates.below_scale, new.candidates.kind != CONVEX)
    # the sampling scale alone sees the teeth: a scale below the sample spacing changes nothing
    spacing_mm = 1e3 * np.linalg.norm(np.diff(paper.candidates.xy_m, axis=0), axis=1).mean()
    kind, below = classify_at_scale(paper.contour_xy_m, paper.candidates.turn_deg, 10.0,
                                    0.5e-3 * spacing_mm)
    assert np.array_equal(kind, paper.candidates.kind) and not below.any()


@pytest.mark.parametrize("make", [shapes.square, shapes.l_shape, shapes.ring, shapes.disc,
                                  shapes.star, lambda: shapes.square(10.0)])
def test_shapes_without_small_features_keep_every_class_and_quadruple(make):
    paper = plan(make(), feature_scale_mm=0.0)
    new = plan(make())
    assert np.array_equal(new.candidates.kind, paper.candidates.kind)
    assert not new.candidates.below_scale.any()
    assert np.array_equal(new.quadruples, paper.quadruples)


def test_a_lone_corner_stays_convex_and_a_notch_is_ignored():
    """classify_at_scale on a 100 mm square sampled every 2 mm: its corners turn 90 degrees and
    never turn back, so they stay convex at any scale. A 2 mm notch in the bottom side makes its
    two shoulders convex (and, grown, the notch and the points beside the shoulders: five); the
    notch turns back within the scale, so at 6 mm those five are let go, at 0 none."""
    from wiregrasp_batch.planning.contour import make_clockwise, turning_angles_deg

    side = np.linspace(0, 100, 51)[:-1]
    square = make_clockwise(np.concatenate([
        np.stack([side, np.zeros(50)], 1), np.stack([np.full(50, 100.0), side], 1),
        np.stack([100 - side, np.full(50, 100.0)], 1), np.stack([np.zeros(50), 100 - side], 1)]))
    at = lambda x, y: int(np.flatnonzero((square == [x, y]).all(axis=1))[0])  # noqa: E731
    corners = [at(0, 0), at(100, 0), at(100, 100), at(0, 100)]
    notched = square.copy()
    notched[at(50, 0), 1] = 2.0  # pushed 2 mm into the part
    five = [at(x, 0) for x in (46, 48, 50, 52, 54)]
    for poly in (square, notched):
        poly_m = poly * 1e-3
        turn = turning_angles_deg(poly_m)
        paper = classify(turn, 10.0)
        kind, below = classify_at_scale(poly_m, turn, 10.0, 6e-3)
        assert all(kind[c] == CONVEX for c in corners)
        zero_kind, zero_below = classify_at_scale(poly_m, turn, 10.0, 0.0)
        assert np.array_equal(zero_kind, paper) and not zero_below.any()
        if poly is square:
            assert np.array_equal(kind, paper) and not below.any()
        else:
            assert np.flatnonzero(paper[five] == CONVEX).tolist() == [0, 1, 2, 3, 4]
            assert sorted(np.flatnonzero(below).tolist()) == sorted(five)
            assert not (kind[five] == CONVEX).any()


@pytest.mark.parametrize("name, as_is", [("trimesh__plate_holes.STL", 19959),
                                         ("pybullet__quadruped_microtaur_fr12_h101.stl", 8999),
                                         ("trimesh__angle_block.STL", 8845)])
def test_shipped_parts_at_scale_zero_and_merged_keep_their_counts(name, as_is):
    """The valid quadruples of shipped parts at the paper's rule (feature scale 0, one merged
    part) as the planner counted them before feature scale and bodies existed."""
    from wiregrasp_batch.pipeline import plan as plan_file

    cfg = Config(plan=PlanParams(bodies="merged", feature_scale_mm=0.0))
    _, p = plan_file(os.path.join(SCENE_PARTS, name), cfg)
    assert len(p.quadruples) == as_is


def test_gear_grasps_succeed_in_the_physics():
    """Eight seeded gear quadruples at the default scale, lifted on MuJoCo C (0.5 s: 40 mm of
    rise) with the gear's exact convex pieces (its root polygon and 24 tooth prisms): every one
    carries the gear."""
    pytest.importorskip("mujoco")
    from wiregrasp_batch.pipeline import prepare, validate

    cfg = Config(plan=PlanParams(units="mm"),
                 sim=SimParams(backend="mujoco", lift_s=0.5, settle_s=0.05, max_combinations=8))
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        stl = shapes.write_binary_stl(os.path.join(d, "gear.stl"), shapes.gear())
        prep = prepare(stl, cfg, decompose=False)
    assert prep.n_valid > 1000 and prep.n_grasps == 8
    prep = dataclasses.replace(prep, pieces=shapes.gear_pieces())
    v = validate(prep, cfg)
    assert v.result.counts["success"] == 8, v.result.counts


RIM = dict(teeth=40, pitch_mm=8.0, depth_mm=4.0)  # 101.9 mm across: teeth wider than 4.5 mm


def test_a_toothed_rim_gets_its_tooth_roots_at_the_defaults():
    """40 teeth of pitch 8 mm, 4 mm deep: the 81 samples fall alternately on teeth and gaps,
    all convex or next to a convex one; the finer sampling finds a concave root in every gap,
    thinned to one point per root (usable) and one per tooth (convex), pointing at the axis."""
    tris = shapes.toothed_rim(**RIM)
    p = plan(tris)
    assert p.refined is not None and p.refined["n_coarse"] == 81
    assert p.refined["coarse_no_grasp"].startswith("every point is convex")
    assert p.no_grasp is None and len(p.quadruples) > 1000
    c = p.candidates
    assert len(c.xy_m) == 80 and c.usable.sum() == 40 and (c.kind[c.usable] == 0).all()
    r_tip = RIM["teeth"] * RIM["pitch_mm"] / (2 * np.pi) * 1e-3
    radius = np.linalg.norm(c.xy_m[c.usable], axis=1)
    assert radius.max() < r_tip  # every usable point is down in a gap, below the tooth tips
    inward = -c.xy_m[c.usable] / radius[:, None]
    assert np.sum(inward * c.dir_xy[c.usable], axis=1).min() > 0.99
    # the paper's rule (scale 0) is the paper's sampling too: no refinement, no grasp
    paper = plan(tris, feature_scale_mm=0.0)
    assert paper.refined is None and len(paper.quadruples) == 0


def test_teeth_too_narrow_for_a_wire_give_a_flat_rim():
    """60 teeth of pitch 6 mm, 3 mm deep: the wire (3 mm across with its clearance) does not
    reach down a gap, the finer sampling lets every tooth go (below the feature scale), and
    the rim is one run of usable points, thinned to points around the whole turn."""
    p = plan(shapes.toothed_rim(teeth=60, pitch_mm=6.0, depth_mm=3.0))
    assert p.refined is not None and len(p.quadruples) > 100
    c = p.candidates
    assert c.usable.all() and 20 <= len(c.xy_m) <= 41
    angle = np.sort(np.arctan2(c.xy_m[:, 1], c.xy_m[:, 0]))
    assert np.diff(np.r_[angle, angle[0] + 2 * np.pi]).max() < 3 * 2 * np.pi / len(angle)


def test_toothed_rim_grasps_lift_the_rim():
    """Eight seeded grasps of the rim at the defaults (tooth roots), lifted on MuJoCo C (0.5 s:
    40 mm of rise) with its exact convex pieces: every one carries it."""
    pytest.importorskip("mujoco")
    import tempfile

    from wiregrasp_batch.pipeline import prepare, validate

    cfg = Config(plan=PlanParams(units="mm"),
                 sim=SimParams(backend="mujoco", lift_s=0.5, settle_s=0.05, max_combinations=8))
    with tempfile.TemporaryDirectory() as d:
        stl = shapes.write_binary_stl(os.path.join(d, "rim.stl"), shapes.toothed_rim(**RIM))
        prep = prepare(stl, cfg, decompose=False)
    assert prep.plan.refined is not None and prep.n_grasps == 8
    prep = dataclasses.replace(prep, pieces=shapes.toothed_rim_pieces(**RIM))
    v = validate(prep, cfg)
    assert v.result.counts["success"] == 8, v.result.counts
