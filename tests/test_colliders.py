"""The convex pieces made true at the bed and the hooks (``physics/colliders.py``), on shapes
with known answers: a box (its own piece: nothing to do), a box whose pieces bulge near one
hook (found to the micrometre, refined away), the toothed ring whose CoACD pieces bridge gaps
where the hooks stand (found inside, cleared; unstable on CoACD's pieces, lifted on the
refined ones), and an L laid flat whose pieces stand 0.3-0.5 mm off the bed (corrected; it
then rests without moving)."""

import dataclasses
import os

import numpy as np
import pytest
import shapes
from helpers import box_part

from wiregrasp_batch import pipeline
from wiregrasp_batch.params import Config, PlanParams, SceneParams, SimParams
from wiregrasp_batch.physics import colliders as col
from wiregrasp_batch.planning.hooks import HookPoses, hook_geometry
from wiregrasp_batch.planning.part import make_part
from wiregrasp_batch.planning.plan import plan_part

TOL, BED_TOL = 1e-4, 5e-5
WIRE_R = 0.4e-3


def hooks_of(plan, config=None):
    """The hooks of a plan's usable candidate points at the default geometry."""
    cfg = config or Config()
    c = plan.candidates
    geo = hook_geometry(cfg.plan, cfg.scene, float(plan.part.bounds_m[0, 2]))
    return col.Hooks(c.xy_m[c.usable], c.dir_xy[c.usable], geo.wire_radius_m, geo.tip_length_m,
                     geo.tip_z_m, cfg.scene.wire_length_mm * 1e-3)


def box_plan():
    return plan_part("box", shapes.square(40.0, 10.0), PlanParams(units="mm"))


def own_piece(part):
    return [(part.vertices, part.faces.astype(np.int32))]


def make_true(part, pieces, hooks, max_added=32):
    return col.make_true(part.vertices, part.faces, pieces, hooks, TOL, BED_TOL, max_added,
                         60.0, 64)


def bump(hooks, i, out_m, half_width_m=3e-3, depth_m=2e-3, height_m=10e-3):
    """A triangular prism standing on the box's face in front of hook ``i``: its ridge (a
    vertical edge at the hook's tangential position) ``out_m`` outside the face, its base
    ``depth_m`` inside it. The box's face is where the tip points: the side the hook stands
    beside, 20 mm from the centre."""
    d = hooks.dir_xy[i]
    t = np.array([-d[1], d[0]])
    face = hooks.xy_m[i] + d * (np.abs(hooks.xy_m[i] @ d) - 0.020)  # the hook's foot on it
    pts = []
    for z in (0.0, height_m):
        for s in (-half_width_m, half_width_m):
            pts += [[*(face + t * s - d * 0.0), z], [*(face + t * s + d * depth_m), z]]
        pts.append([*(face - d * out_m), z])
    return col.make_piece(np.array(pts)).as_tuple()


def test_a_box_that_is_its_own_piece_needs_nothing():
    """The box as its one piece: it meets the bed at its four bottom corners exactly, no hook
    starts inside it (each tip 0.5 mm under the part, each wire the outline's 1.5 mm off its
    side), nothing bulges, nothing is refined."""
    p = box_plan()
    hooks = hooks_of(p)
    c = make_true(p.part, own_piece(p.part), hooks)
    assert c.bed_before.n_vertices == 4 and c.bed_before.deviation_m == 0.0
    assert c.bed_before.lowest_m == 0.0 and c.bed_added == 0
    assert not c.before.failing(TOL).any() and np.all(c.before.bulge_m == 0.0)
    # the tip's top is the tip gap under the part: the deepest is minus that gap
    assert np.allclose(c.before.depth_m, -0.5e-3, atol=1e-9)
    assert c.refinement.n_replaced == 0 and c.method == "none needed"
    assert len(c.pieces) == 1 and np.array_equal(c.pieces[0][0], p.part.vertices)
    assert all(r is None for r in c.reasons)


def test_a_bump_near_one_hook_is_measured_and_refined_away():
    """A prism standing 1.2 mm out of the box's face in front of one hook: the hook's wire,
    whose axis stands ``a`` off the face, starts 1.2 mm + wire radius - a inside it, the piece
    bulges 1.2 mm past the part there; its true material (its base inside the box) is convex,
    so refinement replaces it by that, exactly: nothing bulges, nothing is inside, no cut."""
    p = box_plan()
    hooks = hooks_of(p)
    i = 5
    a = float(np.abs(hooks.xy_m[i] @ hooks.dir_xy[i]) - 0.020)
    pieces = own_piece(p.part) + [bump(hooks, i, 1.2e-3)]
    c = make_true(p.part, pieces, hooks)
    assert c.before.depth_m[i] == pytest.approx(1.2e-3 + WIRE_R - a, abs=1e-8)
    assert c.before.bulge_m[i] == pytest.approx(1.2e-3, abs=col.PRECISION_M)
    failing = np.flatnonzero(c.before.failing(TOL))
    assert i in failing and len(failing) < len(hooks)  # only the hooks near the bump
    assert c.refinement.n_replaced == 1 and c.refinement.n_cuts == 0
    assert len(c.pieces) == 2
    assert not c.after.failing(TOL).any() and c.after.bulge_m.max() <= col.PRECISION_M
    assert c.after.depth_m[i] < 0


def test_a_bump_under_the_tolerance_is_left_alone():
    """A prism 0.08 mm out of the face: measured (0.08 mm, to the micrometre) and kept."""
    p = box_plan()
    hooks = hooks_of(p)
    c = make_true(p.part, own_piece(p.part) + [bump(hooks, 5, 0.08e-3)], hooks)
    assert c.before.bulge_m[5] == pytest.approx(0.08e-3, abs=col.PRECISION_M)
    assert not c.before.failing(TOL).any() and c.refinement.n_replaced == 0


def test_grasps_still_inside_are_not_lifted_and_say_why(tmp_path, monkeypatch):
    """The box with the 1.2 mm bump, refinement off (``--refine-pieces 0``): the grasps on the
    bump's hook start inside the pieces and are left out of the lift with their depth and
    reason, the others lifted; with refinement, none is left out."""
    stl = shapes.write_binary_stl(tmp_path / "box.stl", shapes.square(40.0, 10.0))
    hooks = hooks_of(box_plan())
    pieces = own_piece(box_part()) + [bump(hooks, 5, 1.2e-3)]
    monkeypatch.setattr(pipeline, "decompose_part", lambda *a, **k: (pieces, False))
    off = Config(plan=PlanParams(units="mm"), scene=SceneParams(refine_pieces=0),
                 sim=SimParams(max_combinations=200))
    prep = pipeline.prepare(str(stl), off, cache_dir=str(tmp_path))
    out = prep.not_lifted
    assert out is not None and len(out) > 0
    assert len(out) + prep.n_grasps == 200
    rows = prep.colliders.rows_of(out.poses.xy_m, out.poses.yaw_rad)
    assert np.all((rows == 5).any(axis=1))  # each uses the bump's hook
    assert not np.any(prep.colliders.rows_of(prep.poses.xy_m, prep.poses.yaw_rad) == 5)
    assert np.allclose(out.depth_m, prep.colliders.before.depth_m[5])
    assert all("inside the convex pieces" in r and "--refine-pieces 0" in r for r in out.reasons)
    on = dataclasses.replace(off, scene=SceneParams())
    prep = pipeline.prepare(str(stl), on, cache_dir=str(tmp_path))
    assert prep.not_lifted is None and prep.n_grasps == 200
    assert prep.colliders.after.bulge_m.max() <= col.PRECISION_M


def test_figures_come_back_from_the_cache(tmp_path, monkeypatch):
    """A second prepare reads the refined pieces and every figure back from the cache."""
    stl = shapes.write_binary_stl(tmp_path / "box.stl", shapes.square(40.0, 10.0))
    pieces = own_piece(box_part()) + [bump(hooks_of(box_plan()), 5, 1.2e-3)]
    monkeypatch.setattr(pipeline, "decompose_part", lambda *a, **k: (pieces, False))
    cfg = Config(plan=PlanParams(units="mm"), sim=SimParams(max_combinations=8))
    a = pipeline.prepare(str(stl), cfg, cache_dir=str(tmp_path))
    b = pipeline.prepare(str(stl), cfg, cache_dir=str(tmp_path))
    assert not a.colliders_cached and b.colliders_cached
    assert col.colliders_to_dict(a.colliders) == col.colliders_to_dict(b.colliders)
    assert all(np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1])
               for x, y in zip(a.pieces, b.pieces, strict=True))


RING = Config(plan=PlanParams(units="mm"), sim=SimParams(backend="mujoco", lift_s=1.0))


@pytest.fixture(scope="module")
def ring(tmp_path_factory):
    """The toothed ring prepared at the defaults (its CoACD pieces from tests/data/coacd),
    every valid quadruple, and the CoACD pieces."""
    d = tmp_path_factory.mktemp("ring")
    stl = shapes.write_binary_stl(os.path.join(d, "ring.stl"), shapes.toothed_ring())
    prep = pipeline.prepare(stl, RING)
    base, hit = pipeline.decompose_part(prep.part, RING.scene)
    assert hit  # the seeded decomposition, not a cold CoACD run
    return prep, base, stl


def test_the_ring_starts_inside_its_coacd_pieces_at_tooth_roots(ring):
    """The planner's 24 points are its tooth roots (concave); CoACD's pieces bridge some gaps:
    wires there start inside them (7 points, up to 0.93 mm: deeper than the wire is thick),
    and they bulge past the part near most roots (up to 1.9 mm), hundreds of quadruples
    starting inside."""
    prep, _, _ = ring
    c = prep.colliders
    kinds = prep.plan.candidates.kind[prep.plan.candidates.usable]
    assert len(c.hooks) == 24 and np.all(kinds == 0)
    assert c.before.failing(TOL).sum() >= 20
    assert 0.8e-3 < c.before.depth_m.max() < 1e-3 and (c.before.depth_m > 0).sum() >= 5
    assert c.before.bulge_m.max() > 1.5e-3
    rows = c.rows_of(prep.poses.xy_m, prep.poses.yaw_rad)
    assert (c.before.depth_m[rows] > 0).any(axis=1).sum() > 200


def test_refinement_clears_the_tooth_roots(ring):
    """After refinement no wire or tip starts inside a piece, no grasp is left out, the
    largest bulge near a root is a tenth of what it was; where the piece budget ran out the
    points say so; the pieces still cover the ring (its volume, to CoACD's own shortfall) and
    meet the bed as it does."""
    prep, base, _ = ring
    c = prep.colliders
    assert np.all(c.after.depth_m <= 0) and prep.not_lifted is None
    assert c.after.bulge_m.max() < 0.1 * c.before.bulge_m.max()
    for i in np.flatnonzero(c.after.failing(TOL)):
        assert "budget" in c.reasons[i]
    assert c.bed_after.deviation_m <= BED_TOL
    tp = col.TruePart(prep.part.vertices, prep.part.faces)

    def uncovered(pieces):
        u = col.Piece(*pieces[0]).manifold
        for p in pieces[1:]:
            u = u + col.Piece(*p).manifold
        return (tp.solid - u).volume()

    assert uncovered(c.pieces) <= uncovered(base) + 1e-12


def test_the_ring_lifts_where_its_coacd_pieces_leave_it_unstable(ring):
    """Six seeded grasps whose wires start more than the wire's thickness inside CoACD's
    pieces, lifted 1 s on MuJoCo C at the defaults: on CoACD's pieces every one is unstable
    (the part starts sunk into a wire), on the refined pieces every one succeeds."""
    prep, base, _ = ring
    rows = prep.colliders.rows_of(prep.poses.xy_m, prep.poses.yaw_rad)
    deep = prep.colliders.before.depth_m[rows].max(axis=1) > 0.8e-3
    pick = np.random.default_rng(0).choice(np.flatnonzero(deep), 6, replace=False)
    sub = dataclasses.replace(prep, poses=HookPoses(prep.poses.xy_m[pick],
                                                    prep.poses.yaw_rad[pick]),
                              indices=prep.indices[pick], grasp_ids=prep.ids[pick])
    v = pipeline.validate(dataclasses.replace(sub, pieces=base), RING)
    assert v.result.counts["unstable"] == 6, v.result.counts
    v = pipeline.validate(sub, RING)
    assert v.result.counts["success"] == 6, v.result.counts


def test_a_replay_lifts_on_the_pieces_the_run_lifted_on(ring):
    """``replay`` rebuilds a run's part from its STL: its pieces are the refined ones the run
    lifted on (from the caches), not CoACD's."""
    pytest.importorskip("mujoco")
    from wiregrasp_batch.reporting.replay import lifted_part

    prep, base, stl = ring
    doc = {"part": stl, "body": None,
           "combinations": [{"grasp": 0, "indices": prep.indices[0].tolist(), "hooks": []}]}
    _, pieces = lifted_part(doc, RING)
    assert len(pieces) == len(prep.pieces) != len(base)
    assert all(np.array_equal(a[0], b[0]) for a, b in zip(pieces, prep.pieces, strict=True))


def raised_l():
    """An L plate (40 mm, arms 15 mm, 6 mm thick) laid flat, and its exact pieces (its two
    boxes) with their bottom corners raised 0.3-0.5 mm, each by its own amount."""
    part = make_part(shapes.l_shape(40.0, 15.0, 6.0), "mm", "flat")
    rot = part.transform[:3, :3]
    z0 = part.vertices[:, 2].min()
    rng = np.random.default_rng(3)
    pieces = []
    for (x0, y0), (x1, y1) in (((0, 0), (40, 15)), ((0, 15), (15, 40))):
        corners = np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (0, 6)])
        v = corners * 1e-3 @ rot.T
        low = v[:, 2] < z0 + 1e-9
        assert low.sum() == 4
        v[low, 2] += rng.uniform(0.3e-3, 0.5e-3, 4)
        pieces.append(col.make_piece(v).as_tuple())
    return part, pieces


def rest_motion(part, pieces, rest_s=0.4):
    """How far (m) and how much (degrees) the part moves resting on a plate (``--bed plate``:
    nothing holds it) for ``rest_s`` on MuJoCo C, from its start, its hooks out of reach."""
    pytest.importorskip("mujoco")
    from wiregrasp_batch.physics.scene import build_scene
    from wiregrasp_batch.physics.trace import trace_mujoco
    from wiregrasp_batch.physics.types import Lift

    cfg = Config(scene=SceneParams(bed="plate"),
                 sim=SimParams(backend="mujoco", settle_s=rest_s + 1.0, lift_s=rest_s + 1.1))
    mjm, info, _ = build_scene(pieces, float(part.bounds_m[0, 2]), cfg.plan, cfg.scene, cfg.sim)
    far = np.array([[1.0, 0.0], [1.1, 0.0], [1.0, 0.1], [1.1, 0.1]])
    tr = trace_mujoco(Lift.of(cfg, mjm, info), far, np.zeros(4),
                      int(round(rest_s / cfg.sim.timestep_s)), every=10,
                      tip_z=info.tip_z_m - 5e-3)
    q0 = mjm.qpos0[info.part_qposadr:info.part_qposadr + 7]
    moved = np.linalg.norm(tr.pos - q0[:3], axis=1).max()
    turned = np.degrees(2 * np.arccos(np.clip(np.abs(tr.quat @ q0[3:]), 0, 1))).max()
    return float(moved), float(turned)


def test_pieces_off_the_bed_are_corrected_and_the_part_rests_still():
    """The L laid flat on pieces 0.3-0.5 mm off the bed: measured (its resting corners 0.3-0.5
    mm from the pieces), corrected (its six resting vertices added to the pieces above them:
    0 after), and resting on a plate on MuJoCo C it stays within 0.1 mm and 0.1 degree, where
    on the raised pieces it drops by their height and rocks."""
    part, pieces = raised_l()
    hooks = hooks_of(plan_part("l", shapes.l_shape(40.0, 15.0, 6.0),
                               PlanParams(units="mm", orientation="flat")))
    c = make_true(part, pieces, hooks)
    b = c.bed_before
    assert b.n_vertices == 6 and 0.3e-3 <= b.lowest_m < b.deviation_m <= 0.5e-3 + 1e-9
    assert c.bed_added == 6 and c.bed_after.deviation_m <= BED_TOL
    assert c.bed_after.lowest_m == pytest.approx(0.0, abs=1e-12)
    moved, turned = rest_motion(part, pieces)
    assert moved > 0.25e-3
    moved, turned = rest_motion(part, c.pieces)
    assert moved < 0.1e-3 and turned < 0.1, (moved, turned)
