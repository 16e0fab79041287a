"""The decomposition cache: what it stores comes back, with CoACD's time; a broken or hostile
entry is one line and computed again, never an error nor a hang."""

import os

import numpy as np
import pytest
import shapes

from wiregrasp_batch.physics.cache import EntryError, decompose_cached, load_pieces, save_pieces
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


def test_corrupt_entry_is_dropped(tmp_path):
    d = tmp_path / "coacd"
    d.mkdir()
    (d / "bad.npz").write_bytes(b"not an npz")
    with pytest.raises(EntryError, match="not an .npz file"):
        load_pieces(str(tmp_path), "bad")
    assert not (d / "bad.npz").exists()
    assert load_pieces(str(tmp_path), "bad") is None  # then a miss


def test_hit_returns_the_stored_pieces_and_the_time_they_took(tmp_path):
    tris = shapes.square(10.0, 5.0)  # (n, 3, 3) mm; the key depends on the mesh only
    v, f = tris.reshape(-1, 3) * 1e-3, np.arange(3 * len(tris)).reshape(-1, 3)
    key = mesh_key(v, f, 0.05, 64, 32)
    cube = _cube()
    # within the part's bounds: an entry is checked against them
    save_pieces(str(tmp_path), key, [(cube[0] * 5e-3, cube[1])], compute_s=3.0)
    info = {}
    pieces, hit = decompose_cached(v, f, 0.05, 64, 32, str(tmp_path), info)
    assert hit and len(pieces) == 1 and info["compute_s"] == 3.0
    assert os.path.exists(tmp_path / "coacd" / (key + ".npz"))


def _box_mesh():
    """A 10 x 10 x 5 mm box, m: its vertices and faces (convex: no CoACD process)."""
    tris = shapes.square(10.0, 5.0) * 1e-3
    return tris.reshape(-1, 3), np.arange(3 * len(tris)).reshape(-1, 3)


def _entries(v, f):
    """(name, how to plant it at the entry, what the note says) of hostile cache entries."""
    lo, hi = v.min(axis=0), v.max(axis=0)
    box = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                    for z in (lo[2], hi[2])])
    faces = np.array([[0, 1, 3], [0, 3, 2]], np.int32)

    def npz(pieces, **extra):
        from wiregrasp_batch.physics.decompose import pieces_to_npz

        return lambda path: path.write_bytes(pieces_to_npz(pieces, **extra))

    nan = box.copy()
    nan[2, 1] = np.nan
    return [
        ("fifo", os.mkfifo, "a FIFO (named pipe), not a regular file"),
        ("folder", os.mkdir, "a folder, not a regular file"),
        ("text", lambda p: p.write_text("hello, not an archive\n" * 10), "not an .npz file"),
        ("nan", npz([(nan, faces)]), "piece 0 has NaN or infinite vertices"),
        ("none", npz([]), "holds no convex piece"),
        ("faces", npz([(box, faces + 6)]), "piece 0 has faces on vertices it lacks"),
        ("huge", npz([(box * 1000, faces)]), "piece 0 reaches 5 m beyond the part's bounds"),
    ]


def _decompose_into(got: dict, v, f, cache_dir) -> None:
    got["r"] = decompose_cached(v, f, 0.05, 64, 32, cache_dir)


def test_a_hostile_entry_is_noted_once_and_computed_again(tmp_path, caplog, monkeypatch):
    """A cache entry is read only as a regular file (opened non-blocking, of bounded size: a
    FIFO cannot hang the run) and checked once loaded (finite, at least one piece, its faces
    on its vertices, within the part's bounds): anything else is one line, dropped (a folder
    or FIFO left where it is) and the decomposition computed again."""
    import logging
    import threading

    monkeypatch.setattr(logging.getLogger("wiregrasp_batch"), "propagate", True)  # cli's off
    v, f = _box_mesh()
    key = mesh_key(v, f, 0.05, 64, 32)
    entry = tmp_path / "coacd" / (key + ".npz")
    entry.parent.mkdir()
    for name, plant, said in _entries(v, f):
        plant(entry)
        caplog.clear()
        got = {}
        with caplog.at_level(logging.WARNING, logger="wiregrasp_batch"):
            t = threading.Thread(target=_decompose_into, args=(got, v, f, str(tmp_path)),
                                 daemon=True)
            t.start()
            t.join(timeout=20)
        assert not t.is_alive(), f"{name}: the run hangs on the entry"
        pieces, hit = got["r"]
        assert not hit and len(pieces) == 1, name
        assert np.allclose(pieces[0][0].min(axis=0), v.min(axis=0)), name  # the box itself
        (record,) = caplog.records
        message = record.getMessage()
        assert message.startswith(f"the decomposition cache entry {entry}: {said}"), message
        if name in ("fifo", "folder"):  # not the cache's to remove: left, nothing cached
            assert not entry.is_file()
            (os.rmdir if name == "folder" else os.unlink)(entry)
        else:  # computed again and cached in its place
            assert decompose_cached(v, f, 0.05, 64, 32, str(tmp_path))[1], name
            entry.unlink()


def test_the_example_laid_flat_finds_its_shipped_decomposition(tmp_path, monkeypatch):
    """The README's first run (examples/angle_block.stl laid flat, the defaults) does not wait
    for CoACD: its pieces ship with the package (cache.SEEDS), pass the entry's checks and land
    in the user's cache; a part shipped with none is decomposed."""
    from wiregrasp_batch.params import Config, PlanParams
    from wiregrasp_batch.physics import cache
    from wiregrasp_batch.pipeline import body_part, whole_part

    example = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                           "examples", "angle_block.stl")
    config = Config(plan=PlanParams(orientation="flat"))
    part = body_part(whole_part(example, config), config)

    def no_coacd(*args, **kwargs):
        raise AssertionError("CoACD ran")

    monkeypatch.setattr(cache, "decompose_isolated", no_coacd)
    info = {}
    pieces, hit = cache.decompose_part(part, config.scene, str(tmp_path), info)
    assert hit and len(pieces) == 32 and info["compute_s"] > 0
    assert len(os.listdir(tmp_path / "coacd")) == 1  # copied into the cache
    with pytest.raises(AssertionError, match="CoACD ran"):  # nothing shipped for a box
        decompose_cached(*_box_mesh(), 0.05, 64, 32, str(tmp_path / "b"))
