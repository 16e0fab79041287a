"""The decomposition cache: what it stores comes back, with CoACD's time; a broken entry is a
miss, never an error."""

import os

import numpy as np
import shapes

from wiregrasp_batch.physics.cache import decompose_cached, load_pieces, save_pieces
from wiregrasp_batch.physics.decompose import mesh_key


def _cube():
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], np.float64)
    f = np.array([[0, 1, 3], [0, 3, 2]], np.int32)  # any faces: the cache does not look
    return v, f


def test_entry_round_trip_keeps_pieces_and_compute_time(tmp_path):
    pieces = [_cube(), (_cube()[0] + 2.0, _cube()[1])]
    save_pieces(str(tmp_path), "k", pieces, compute_s=12.5)
    info = {}
    back = load_pieces(str(tmp_path), "k", info)
    assert len(back) == 2 and info["compute_s"] == 12.5
    for (v, f), (v2, f2) in zip(pieces, back, strict=True):
        assert np.array_equal(v, v2) and np.array_equal(f, f2)
    save_pieces(str(tmp_path), "old", pieces)  # written without the time: unknown, not 0
    info = {}
    assert load_pieces(str(tmp_path), "old", info) is not None and info["compute_s"] is None


def test_corrupt_entry_is_dropped_as_a_miss(tmp_path):
    d = tmp_path / "coacd"
    d.mkdir()
    (d / "bad.npz").write_bytes(b"not an npz")
    assert load_pieces(str(tmp_path), "bad") is None
    assert not (d / "bad.npz").exists()


def test_hit_returns_the_stored_pieces_and_the_time_they_took(tmp_path):
    tris = shapes.square(10.0, 5.0)  # (n, 3, 3) mm; the key depends on the mesh only
    v, f = tris.reshape(-1, 3) * 1e-3, np.arange(3 * len(tris)).reshape(-1, 3)
    key = mesh_key(v, f, 0.05, 64, 32)
    save_pieces(str(tmp_path), key, [_cube()], compute_s=3.0)
    info = {}
    pieces, hit = decompose_cached(v, f, 0.05, 64, 32, str(tmp_path), info)
    assert hit and len(pieces) == 1 and info["compute_s"] == 3.0
    assert os.path.exists(tmp_path / "coacd" / (key + ".npz"))
