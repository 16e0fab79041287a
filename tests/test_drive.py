"""The lift's motion (``physics/drive.py``): the hooks' rise, speed and step speed on the
timestep grid, the ramps clipped to the rise, the stop and the jump, and its Warp twin
(``physics/drive_warp.py``) giving the host's numbers in float32."""

import numpy as np
import pytest

from wiregrasp_batch.params import SimParams
from wiregrasp_batch.physics.drive import LiftMotion


@pytest.mark.parametrize("height_mm, ramp_s", [(800, 0.1), (20, 0.1), (5, 0.1), (800, 0.0)])
def test_the_hooks_rise_ramps_and_stops_at_the_lift_height(height_mm, ramp_s):
    """The rise of ``--lift-height-mm`` at ``--lift-ramp-s`` on the timestep grid: it ends at
    the lift height, each step's velocity carries the hooks from one grid point to the next,
    the speed never exceeds the lift speed, and the acceleration stays at lift speed / ramp
    time. Ramps that would not fit in the rise are shortened: a 5 mm rise at 0.1 m/s speeds up
    for 50 ms to the lift speed, reached only at that instant, and brakes for 50 ms, reaching
    the top 100 ms after it starts."""
    from wiregrasp_batch.params import SimParams

    v = 0.1
    motion = LiftMotion.of(SimParams(lift_speed_mm_s=1e3 * v, lift_height_mm=height_mm,
                                     lift_ramp_s=ramp_s, settle_s=0.05, lift_s=10.0))
    height_m, dt = 1e-3 * height_mm, motion.timestep_s
    if height_mm == 5:
        assert motion.top_s == pytest.approx(0.05 + 0.1)
        assert motion.speed(0.05 + 0.05) == pytest.approx(v)
        assert motion.speed([0.05 + 0.04, 0.05 + 0.06]) == pytest.approx([0.8 * v, 0.8 * v])
    t = np.arange(int(round((motion.top_s + 0.05) / dt))) * dt
    z, s = motion.rise(t), motion.step_speed(t)
    assert z[0] == 0.0 and z[-1] == height_m
    assert np.abs(z[1:] - (z[:-1] + s[:-1] * dt)).max() < 1e-12
    # the fastest step: the lift speed, or its mean over a step of the peak (50 um/s less)
    ramp = motion.lift_ramp_s
    assert s.min() == 0.0 and v - 0.5 * v * dt / max(ramp, dt) <= s.max() <= v + 1e-12
    accel = np.abs(motion.hook_state(t)[2])
    if ramp > 0:
        assert accel.max() == pytest.approx(v / ramp, rel=1e-6)
    else:  # within one step
        assert accel.max() == pytest.approx(v / dt)


def test_the_stop_and_the_jump_follow_the_rise():
    """With the early success rule on, the hooks stop at the first step count past the top
    and a world proven steady jumps to the brake's first step less 10 ms; with the rule off,
    or the brake past the lift's end, there is neither."""
    sim = SimParams(lift_height_mm=40.0, lift_s=1.0, settle_s=0.05, lift_ramp_s=0.1)
    m = LiftMotion.of(sim)
    assert m.top_s == pytest.approx(0.05 + 0.4 + 0.1)
    assert m.stop_step == 1100 and m.jump_step == 900 - 20
    assert m.t_end_s == pytest.approx(1.0)
    assert not m.may_open(m.stop_step - 1, sim.steady_steps) and m.may_open(m.stop_step, 500)
    z, t = m.jump(0.01, 0.3, 20)
    assert t == pytest.approx(0.31) and z == pytest.approx(0.01 + 0.1 * 0.01)
    off = LiftMotion.of(SimParams(lift_height_mm=40.0, lift_s=1.0, settle_s=0.05,
                                  early_success=False))
    assert (off.stop_step, off.jump_step) == (0, 0)
    assert LiftMotion.of(SimParams(lift_s=2.0)).stop_step == 0  # the brake after 8.1 s


@pytest.mark.parametrize("ramp_s", [0.1, 0.0])
def test_the_warp_twin_gives_the_hosts_motion(ramp_s):
    """The device's rise, speed, step speed, window opening and jump at times over the whole
    lift (the ramps, the cruise, the top) are the host's to float32's precision."""
    wp = pytest.importorskip("warp")
    from wiregrasp_batch.physics import drive_warp

    m = LiftMotion.of(SimParams(lift_height_mm=40.0, lift_s=1.0, settle_s=0.05,
                                lift_ramp_s=ramp_s))

    @wp.kernel
    def evaluate(motion: drive_warp.LiftMotion, t_in: wp.array(dtype=float),
                 out: wp.array2d(dtype=float)):
        i = wp.tid()
        t = t_in[i]
        out[i, 0] = drive_warp.rise(motion, t)
        out[i, 1] = drive_warp.speed(motion, t)
        out[i, 2] = drive_warp.step_speed(motion, t)
        out[i, 3] = float(drive_warp.may_open(motion, i * 10, 500))
        z, t1 = drive_warp.jump(motion, 0.01, t, 20)
        out[i, 4] = z
        out[i, 5] = t1
        out[i, 6] = drive_warp.top_s(motion)

    t = np.arange(0, 2400, 7) * m.timestep_s
    with wp.ScopedDevice("cpu"):
        got = wp.zeros((len(t), 7), dtype=float)
        wp.launch(evaluate, dim=len(t), inputs=[drive_warp.lift_motion(m),
                                               wp.array(t.astype(np.float32), dtype=float)],
                  outputs=[got])
        got = got.numpy()
    t32 = t.astype(np.float32).astype(np.float64)
    assert np.allclose(got[:, 0], m.rise(t32), atol=2e-7)
    assert np.allclose(got[:, 1], m.speed(t32), atol=1e-5)
    assert np.allclose(got[:, 2], m.step_speed(t32), atol=1e-4)
    assert got[:, 3].tolist() == m.may_open(np.arange(len(t)) * 10, 500).astype(float).tolist()
    jumps = np.array([m.jump(0.01, x, 20) for x in t32])
    assert np.allclose(got[:, 4:6], jumps, atol=2e-7)
    assert np.allclose(got[:, 6], m.top_s)
