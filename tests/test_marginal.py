"""Marginal verdicts (physics/marginal.py): successes near a threshold and failures that crept
over one are flagged, with the reason; a part never picked up and an untrusted lift never are;
the answer sends a marginal success only once trials have tested it."""

import math

import numpy as np

from wiregrasp_batch.params import SimParams
from wiregrasp_batch.physics.codes import Verdict
from wiregrasp_batch.physics.marginal import Bands, marginal

S, F, T, U = Verdict.SUCCESS, Verdict.FALL, Verdict.TILT, Verdict.UNSTABLE
TILT, FALL = math.radians(10.0), 5e-3
BANDS = Bands(tilt_rad=math.radians(1.0), slip_m=1e-3, spin_rad_s=math.radians(10.0),
              drop_m_s=10e-3)


def test_marginal_verdicts_and_their_reasons():
    cases = [  # code, tilt deg, slip mm, spin deg/s, drop mm/s, picked up, marginal
        (S, 2.0, 0.1, 0, 0, True, False),     # clear success
        (S, 9.2, 0.1, 0, 0, True, True),      # within 1 degree of the tilt threshold
        (S, 2.0, 4.5, 0, 0, True, True),      # within 1 mm of the fall threshold
        (T, 10.1, 0.0, 3.0, 0, True, True),   # crept over the tilt threshold
        (T, 10.5, 0.0, 90.0, 0, True, False),  # toppled
        (F, 1.0, 5.1, 0, 2.0, True, True),    # slid past the fall threshold
        (F, 1.0, 5.1, 0, 80.0, True, False),  # dropped off the tips
        (F, 0.0, 0.0, 0, 100.0, False, False),  # never picked up: geometry, not marginal
        (F, 0.0, 0.0, 0, 1.0, False, False),  # never picked up, whatever its speed
        (U, 9.9, 4.9, 0, 0, True, False),     # untrusted: not a verdict on the grasp
    ]
    code, tilt, slip, spin, drop, picked, want = (np.array(c) for c in zip(*cases, strict=True))
    flags, why = marginal(code, np.radians(tilt), slip * 1e-3, np.radians(spin), drop * 1e-3,
                          np.where(picked, 0.2, -1.0), TILT, FALL, BANDS)
    assert flags.tolist() == want.tolist()
    assert [w is not None for w in why] == want.tolist()
    assert why[1] == "tilt 9.20 of 10 deg" and why[2] == "drop 4.50 of 5 mm"
    assert why[3] == "crept past the tilt threshold at 3.00 deg/s"
    assert why[5] == "slid past the fall threshold at 2.00 mm/s"


def test_the_bands_come_from_the_options():
    b = Bands.of(SimParams(marginal_tilt_deg=2.0, marginal_slip_mm=0.5, marginal_spin_deg_s=4.0,
                           marginal_drop_mm_s=3.0))
    assert b == Bands(math.radians(2.0), 0.5e-3, math.radians(4.0), 3e-3)
    flags, _ = marginal([S], [math.radians(7.5)], [0.0], [0.0], [0.0], [0.1], TILT, FALL, b)
    assert not flags[0]  # 2.5 degrees from the threshold, outside a 2 degree band


def test_without_trials_the_answer_is_no_marginal_success(tmp_path, capsys):
    """The box's known grasps lifted without a ranking: the level lift is sent; with a drop
    band so wide that every success is marginal, none is sent, and the reason says to rank."""
    import json

    from helpers import SHORT_ARGS, known_placements, run_cli, write_box

    stl = write_box(tmp_path)
    xy, d = known_placements()
    grasps = [[{"x_m": float(xy[k, h, 0]), "y_m": float(xy[k, h, 1]), "dir": d[k, h].tolist()}
               for h in range(4)] for k in range(len(xy))]
    (tmp_path / "g.json").write_text(json.dumps(grasps))
    for band, sent in (("1", True), ("5", False)):  # a band as wide as the threshold
        out = tmp_path / f"o{band}"
        code, _, err = run_cli(capsys, "validate", stl, "--grasps", tmp_path / "g.json", "--out",
                               out, "--trials", "0", "--backend", "mujoco", "--quiet",
                               "--marginal-slip-mm", band, *SHORT_ARGS)
        doc = json.loads((out / "results.json").read_text())
        ok = [c for c in doc["combinations"] if c["verdict"] == "success"]
        assert ok and all(c["marginal"] is (not sent) for c in ok), err
        assert doc["summary"]["n_marginal_success"] == (0 if sent else len(ok))
        if sent:
            assert code == 0 and doc["best"]["grasp"] == ok[0]["grasp"]
        else:
            assert code == 3 and doc["best"] is None
            assert "marginal" in doc["no_best"]["reason"] and "--trials" in doc["no_best"]["reason"]
