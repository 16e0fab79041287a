"""Bodies by contact: FCL (python-fcl) against manifold3d for the shells' contact test, on
synthetic files whose answers are known and on the shipped parts; and splitting a file of many
copies.

    python scripts/bench_bodies.py [--json OUT.json]

For each case: the shells, the bodies found, and the seconds of the contact test with each
library (manifold3d: a shell it cannot build as a solid, an open one, makes the test fail;
its pairs are then counted as failures). Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))

import shapes  # noqa: E402

from wiregrasp_batch.planning import contact  # noqa: E402
from wiregrasp_batch.planning.bodies import (  # noqa: E402
    _inside,
    find_bodies,
    merged_mesh,
    shell_labels,
)

GAP_MM = 0.1


def sphere_pair(subdivisions=5, gap_mm=0.05):
    """Two 20 mm spheres of 20480 triangles each, ``gap_mm`` apart."""
    import trimesh

    s = trimesh.creation.icosphere(subdivisions, radius=10.0)
    t = s.vertices[s.faces]
    return np.concatenate([t, t + [20.0 + gap_mm, 0, 0]])


def cubes_on_plate_and_a_sphere(n=100, subdivisions=7):
    """A 200 x 200 x 5 mm plate with ``n`` 5 mm cubes standing on it (each touching it), and
    apart from them a 20 mm sphere of 20 x 4^subdivisions triangles (327,680): a file whose
    one large shell must not make every small shell's contact test cost its size."""
    import trimesh

    plate = shapes.box((0, 0), (200, 200, 5))
    cubes = [shapes.box((-90 + 18 * (k % 10), -90 + 18 * (k // 10)), (5, 5, 5)) + [0, 0, 5]
             for k in range(n)]
    s = trimesh.creation.icosphere(subdivisions, radius=10.0)
    return np.concatenate([plate, *cubes, s.vertices[s.faces] + [150.0, 0, 10]])


def open_box_on_plate():
    """A plate with an open box (its top missing) standing on it."""
    return np.concatenate([shapes.box((0, 0), (40, 40, 10)),
                           shapes.box((0, 0), (10, 10, 10))[2:] + [0, 0, 10]])


def root_shells(tris):
    """The shells that are not nested in another (as ``find_bodies`` takes them), as
    (vertices, faces) each."""
    verts, vid = merged_mesh(tris)
    label = shell_labels(vid)
    shells = [np.flatnonzero(label == k) for k in range(label.max() + 1)]
    lo = np.array([tris[s].reshape(-1, 3).min(0) for s in shells])
    hi = np.array([tris[s].reshape(-1, 3).max(0) for s in shells])
    tol = 1e-9 * float(np.ptp(tris.reshape(-1, 3), axis=0).max())
    roots = [k for k in range(len(shells)) if not any(
        j != k and _inside(tris[shells[j]], lo[j], hi[j], tris[shells[k]], tol)
        for j in range(len(shells)) if np.prod(hi[j] - lo[j]) > np.prod(hi[k] - lo[k]))]
    return [(verts, vid[shells[r]]) for r in roots]


def manifold_contacts(shells, gap):
    """The contact test with manifold3d: solids whose gap (``Manifold.min_gap``) is within
    ``gap`` or that overlap. Returns (pairs in contact, pairs it could not test)."""
    import manifold3d as m3

    solids = []
    for v, f in shells:
        used, inv = np.unique(f, return_inverse=True)
        s = m3.Manifold(m3.Mesh64(np.ascontiguousarray(v[used]),
                                  np.ascontiguousarray(inv.reshape(-1, 3).astype(np.uint64))))
        solids.append(s if s.status() == m3.Error.NoError else None)
    lo = np.array([np.min(v[np.unique(f)], axis=0) for v, f in shells])
    hi = np.array([np.max(v[np.unique(f)], axis=0) for v, f in shells])
    found, failed = [], 0
    for a, b in contact.box_pairs(lo, hi, gap):
        if solids[a] is None or solids[b] is None:
            failed += 1
            continue
        overlap = (solids[a] ^ solids[b]).volume() > 0
        if overlap or solids[a].min_gap(solids[b], 2 * gap) <= gap:
            found.append((int(a), int(b)))
    return found, failed


def timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t0


def cases():
    yield "sunk boxes (2 crossing shells)", shapes.sunk_boxes(), 1
    yield "boxes 1 mm apart", shapes.gapped_boxes(1.0), 2
    yield "boxes 0.05 mm apart", shapes.gapped_boxes(0.05), 1
    yield "plate with bolts (12 touching shells)", shapes.plate_with_bolts(), 1
    yield "finger (3 crossing shells)", shapes.finger(), 1
    yield "open box on a plate", open_box_on_plate(), 1
    yield "two spheres of 20480 triangles, 0.05 mm apart", sphere_pair(), 1
    yield "300 cubes 5 mm apart", shapes.copies(300), 300
    yield ("plate with 100 cubes on it, a sphere of 327680 triangles apart",
           cubes_on_plate_and_a_sphere(), 2)
    parts = os.path.join(ROOT, "scenes", "parts")
    from wiregrasp_batch.planning.loading import read_stl

    for name in sorted(os.listdir(parts)):
        if name.lower().endswith(".stl"):
            yield name, read_stl(os.path.join(parts, name)).triangles, None


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    rows = []
    for name, tris, expect in cases():
        tris = np.asarray(tris, np.float64)
        shells = root_shells(tris)
        fcl_pairs, t_fcl = timed(contact.find_contacts, shells, GAP_MM)
        (m_pairs, failed), t_m = timed(manifold_contacts, shells, GAP_MM)
        split, t_split = timed(find_bodies, tris, 0.01, GAP_MM)
        rows.append({"case": name, "shells": len(shells), "bodies": len(split.bodies),
                     "expected": expect, "fcl_contacts": len(fcl_pairs), "fcl_s": t_fcl,
                     "manifold_contacts": len(m_pairs), "manifold_untestable": failed,
                     "manifold_s": t_m, "find_bodies_s": t_split})
    print("| case | root shells | bodies (expected) | FCL contacts | FCL s | manifold3d contacts "
          "(pairs it could not test) | manifold3d s | find_bodies s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        exp = "" if r["expected"] is None else f" ({r['expected']})"
        print(f"| {r['case']} | {r['shells']} | {r['bodies']}{exp} | {r['fcl_contacts']} | "
              f"{r['fcl_s']:.4f} | {r['manifold_contacts']} ({r['manifold_untestable']}) | "
              f"{r['manifold_s']:.4f} | {r['find_bodies_s']:.3f} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
