"""Meshes whose planning answers are known: prisms extruded from 2D outlines (mm)."""

from __future__ import annotations

import numpy as np


def _ear_clip(p):
    """Triangles (index triples) of a simple CCW polygon by ear clipping."""
    idx = list(range(len(p)))
    out = []

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    while len(idx) > 3:
        for k in range(len(idx)):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % len(idx)]
            a, b, c = p[i0], p[i1], p[i2]
            if cross(a, b, c) <= 1e-12:
                continue
            if any(cross(a, b, p[j]) >= 0 and cross(b, c, p[j]) >= 0 and cross(c, a, p[j]) >= 0
                   for j in idx if j not in (i0, i1, i2)):
                continue
            out.append((i0, i1, i2))
            idx.pop(k)
            break
        else:
            raise ValueError("not a simple polygon")
    out.append(tuple(idx))
    assert len(out) == len(p) - 2, "ear clipping must give n - 2 triangles"
    return out


def _prism(outline, height):
    """Closed prism (n, 3, 3) over a simple CCW outline."""
    p = np.asarray(outline, dtype=np.float64)
    n = len(p)
    tris = []
    for i0, i1, i2 in _ear_clip(p):
        a, b, c = p[i0], p[i1], p[i2]
        tris.append([[*a, height], [*b, height], [*c, height]])
        tris.append([[*a, 0.0], [*c, 0.0], [*b, 0.0]])
    for i in range(n):
        a, b = p[i], p[(i + 1) % n]
        tris.append([[*a, 0.0], [*b, 0.0], [*b, height]])
        tris.append([[*a, 0.0], [*b, height], [*a, height]])
    return np.asarray(tris)


def square(side=40.0, height=10.0):
    h = side / 2
    return _prism([[-h, -h], [h, -h], [h, h], [-h, h]], height)


def disc(radius=20.0, height=10.0, n=256):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return _prism(np.stack([radius * np.cos(t), radius * np.sin(t)], 1), height)


def star(r_out=25.0, r_in=10.0, tips=5, height=8.0):
    t = np.linspace(0, 2 * np.pi, 2 * tips, endpoint=False) + np.pi / 2
    r = np.where(np.arange(2 * tips) % 2 == 0, r_out, r_in)
    return _prism(np.stack([r * np.cos(t), r * np.sin(t)], 1), height)


def l_shape(size=40.0, arm=15.0, height=10.0):
    """L: a size x size square less its upper-right corner; inner corner at (arm, arm)."""
    return _prism([[0, 0], [size, 0], [size, arm], [arm, arm], [arm, size], [0, size]], height)


def ring(r_out=20.0, r_in=12.0, height=6.0, n=256):
    """Annulus: outer and inner cylinders walls, top and bottom annuli (closed)."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    o = np.stack([r_out * np.cos(t), r_out * np.sin(t)], 1)
    i = np.stack([r_in * np.cos(t), r_in * np.sin(t)], 1)
    tris = []
    for k in range(n):
        a, b = o[k], o[(k + 1) % n]
        c, d = i[k], i[(k + 1) % n]
        tris += [[[*a, height], [*b, height], [*d, height]],
                 [[*a, height], [*d, height], [*c, height]]]
        tris += [[[*a, 0], [*d, 0], [*b, 0]], [[*a, 0], [*c, 0], [*d, 0]]]
        tris += [[[*a, 0], [*b, 0], [*b, height]], [[*a, 0], [*b, height], [*a, height]]]
        tris += [[[*c, 0], [*d, height], [*d, 0]], [[*c, 0], [*c, height], [*d, height]]]
    return np.asarray(tris)


def _fan_prism(outline, height):
    """Closed prism (n, 3, 3) over a CCW outline that is star-shaped from the origin (fan
    triangulation: no ear clipping of many vertices)."""
    p = np.asarray(outline, dtype=np.float64)
    tris = []
    for i in range(len(p)):
        a, b = p[i], p[(i + 1) % len(p)]
        tris += [[[0, 0, height], [*a, height], [*b, height]], [[0, 0, 0], [*b, 0], [*a, 0]],
                 [[*a, 0], [*b, 0], [*b, height]], [[*a, 0], [*b, height], [*a, height]]]
    return np.asarray(tris)


def gear_outline(teeth=24, r_tip=19.5, depth=3.4, tip_frac=0.35, root_frac=0.55,
                 toothed=1.0, arc_points=64):
    """CCW outline of a spur gear with trapezoidal teeth (mm): per tooth, root - tip - tip -
    root, spanning ``root_frac`` of the pitch at the root circle and ``tip_frac`` at the tip.
    ``toothed`` < 1: teeth on that fraction of the turn only, the rest a smooth arc of the tip
    radius (``arc_points`` vertices)."""
    r_root = r_tip - depth
    pitch = 2 * np.pi / teeth
    n_teeth = int(round(teeth * toothed))
    pts = []
    for k in range(n_teeth):
        a = (k + 0.5) * pitch
        hr, ht = 0.5 * root_frac * pitch, 0.5 * tip_frac * pitch
        pts += [(r_root, a - hr), (r_tip, a - ht), (r_tip, a + ht), (r_root, a + hr)]
    if n_teeth < teeth:
        for t in np.linspace(n_teeth * pitch, 2 * np.pi, arc_points, endpoint=False):
            pts.append((r_tip, t))
    return np.array([[r * np.cos(t), r * np.sin(t)] for r, t in pts])


def gear(teeth=24, r_tip=19.5, depth=3.4, height=8.0, **kw):
    """Spur gear prism (mm), see :func:`gear_outline`; tooth depth = ``depth``."""
    return _fan_prism(gear_outline(teeth, r_tip, depth, **kw), height)


def gear_pieces(teeth=24, r_tip=19.5, depth=3.4, height=8.0, **kw):
    """The gear's exact convex decomposition, metres: the prism over its root polygon and one
    prism per tooth. List of (vertices (k, 3), faces (j, 3))."""
    import trimesh

    p = gear_outline(teeth, r_tip, depth, **kw) * 1e-3
    rings = [p[0::4], p[3::4]]
    core = np.array([x for pair in zip(*rings, strict=True) for x in pair])
    polys = [core] + [p[4 * k:4 * k + 4] for k in range(teeth)]
    out = []
    for poly in polys:
        v = np.array([[*q, z] for z in (0.0, height * 1e-3) for q in poly])
        hull = trimesh.convex.convex_hull(v)
        out.append((np.asarray(hull.vertices), np.asarray(hull.faces, np.int32)))
    return out


def box(center=(0.0, 0.0), size=(20.0, 20.0, 10.0)):
    """Closed box (12, 3, 3) standing on z = 0 at ``center`` (x, y), mm."""
    cx, cy = center
    hx, hy = size[0] / 2, size[1] / 2
    return _prism([[cx - hx, cy - hy], [cx + hx, cy - hy], [cx + hx, cy + hy],
                   [cx - hx, cy + hy]], size[2])


def write_binary_stl(path, triangles):
    tris = np.asarray(triangles, dtype=np.float32).reshape(-1, 3, 3)
    rec = np.zeros(len(tris), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["v"] = tris
    with open(path, "wb") as f:
        f.write(b"\0" * 80)
        f.write(np.uint32(len(tris)).tobytes())
        f.write(rec.tobytes())
    return str(path)


def write_ascii_stl(path, triangles):
    with open(path, "w") as f:
        f.write("solid test\n")
        for t in np.asarray(triangles).reshape(-1, 3, 3):
            f.write(" facet normal 0 0 0\n  outer loop\n")
            for v in t:
                f.write(f"   vertex {v[0]:.6e} {v[1]:.6e} {v[2]:.6e}\n")
            f.write("  endloop\n endfacet\n")
        f.write("endsolid test\n")
    return str(path)


def sunk_boxes(third_gap_mm=None):
    """A 40 x 40 x 10 mm box with a 20 x 20 x 10 mm box sunk 5 mm into its top (two closed
    shells whose solids intersect: one part as printed); ``third_gap_mm``: a third 20 x 20 x 10
    box that far beside the first (a second part). Triangles (n, 3, 3), mm."""
    parts = [box((0, 0), (40, 40, 10)), box((0, 0), (20, 20, 10)) + [0, 0, 5]]
    if third_gap_mm is not None:
        parts.append(box((20 + third_gap_mm + 10, 0), (20, 20, 10)))
    return np.concatenate(parts)


def gapped_boxes(gap_mm=1.0):
    """Two 30 x 20 x 10 mm boxes ``gap_mm`` apart side by side (two parts)."""
    return np.concatenate([box((0, 0), (30, 20, 10)), box((30 + gap_mm, 0), (30, 20, 10))])


def plate_with_bolts():
    """A robot's top plate as CAD exports it: twelve closed shells that only touch (no shared
    vertex, no overlap): a 100 x 60 x 6 mm plate, eight 10 x 10 x 5 mm bolt heads standing on
    it, a 60 x 5 x 8 mm rib on it and two 20 x 6 x 20 mm brackets against its long sides. Each
    shell is more than 1 % of the plate's volume, so none is a sliver. Triangles, mm."""
    plate = box((0, 0), (100, 60, 6))
    bolts = [box((x, y), (10, 10, 5)) + [0, 0, 6] for x in (-40, -15, 15, 40)
             for y in (-20, 20)]
    rib = box((0, 0), (60, 5, 8)) + [0, 0, 6]
    brackets = [box((0, 33), (20, 6, 20)), box((0, -33), (20, 6, 20))]
    return np.concatenate([plate, *bolts, rib, *brackets])


def finger():
    """A gripper finger of three intersecting closed shells: a 60 x 12 x 8 mm bar, a 16 x 24
    x 14 mm block through one end and a 10 x 10 x 4 mm pad sunk 2 mm into the other end's top
    (one part). Triangles, mm."""
    return np.concatenate([box((0, 0), (60, 12, 8)), box((-28, 0), (16, 24, 14)) + [0, 0, -3],
                           box((25, 0), (10, 10, 4)) + [0, 0, 6]])


def toothed_rim(teeth=40, pitch_mm=8.0, depth_mm=4.0, height=8.0):
    """A spur gear of ``teeth`` trapezoidal teeth whose circular pitch at the tip circle is
    ``pitch_mm`` and whose teeth are ``depth_mm`` deep (the tests' toothed rim: 40 x 8 mm,
    101.9 mm across). Triangles, mm; :func:`gear_pieces` with the same arguments gives its
    exact convex pieces."""
    return gear(**_rim_args(teeth, pitch_mm, depth_mm), height=height)


def toothed_rim_pieces(teeth=40, pitch_mm=8.0, depth_mm=4.0, height=8.0):
    """The exact convex pieces of :func:`toothed_rim`, metres."""
    return gear_pieces(**_rim_args(teeth, pitch_mm, depth_mm), height=height)


def _rim_args(teeth, pitch_mm, depth_mm):
    return {"teeth": teeth, "r_tip": teeth * pitch_mm / (2 * np.pi), "depth": depth_mm}


def toothed_ring(teeth=24, pitch_mm=7.0, depth_mm=4.5, r_in_mm=22.0, height=4.0,
                 root_frac=0.4, tip_frac=0.25):
    """A ring gear: ``teeth`` trapezoidal teeth of circular pitch ``pitch_mm`` at the tip
    circle, ``depth_mm`` deep (:func:`gear_outline`'s, spanning ``root_frac`` of the pitch at
    the root and ``tip_frac`` at the tip), around a bore of radius ``r_in_mm`` (the tests'
    toothed ring: 24 teeth, 53.5 mm across, 4 mm thick, gaps 3.4 mm wide at the root, where
    the planner puts the hooks). CoACD's 32 pieces of it bridge some of the gaps, so that a
    wire at a tooth root starts inside them. Triangles (n, 3, 3), mm: the annulus between the
    outline and the bore meshed quad by quad at the outline's angles."""
    out = gear_outline(**_rim_args(teeth, pitch_mm, depth_mm), tip_frac=tip_frac,
                       root_frac=root_frac)
    angle = np.arctan2(out[:, 1], out[:, 0])
    inner = r_in_mm * np.stack([np.cos(angle), np.sin(angle)], 1)
    n, tris = len(out), []
    for k in range(n):
        a, b = out[k], out[(k + 1) % n]
        c, d = inner[k], inner[(k + 1) % n]
        for z, up in ((height, True), (0.0, False)):
            for t in ((a, b, d), (a, d, c)):
                t3 = [[*q, z] for q in t]
                tris.append(t3 if up else t3[::-1])
        tris += [[[*a, 0], [*b, 0], [*b, height]], [[*a, 0], [*b, height], [*a, height]]]
        tris += [[[*c, 0], [*d, height], [*d, 0]], [[*c, 0], [*c, height], [*d, height]]]
    return np.asarray(tris)


def copies(n=300, size_mm=5.0, spacing_mm=10.0, per_row=20):
    """``n`` identical ``size_mm`` cubes on a grid ``spacing_mm`` apart (exact translated
    copies: every coordinate a multiple of 0.5 mm). Triangles, mm."""
    cube = box((0, 0), (size_mm, size_mm, size_mm))
    return np.concatenate([cube + [spacing_mm * (k % per_row), spacing_mm * (k // per_row), 0]
                           for k in range(n)])


def rotate_z(triangles, angle_deg, about=(0.0, 0.0)):
    """Triangles turned by ``angle_deg`` about the vertical axis through ``about`` (x, y)."""
    t = np.radians(angle_deg)
    c, s = np.cos(t), np.sin(t)
    p = np.asarray(triangles, dtype=np.float64).copy()
    x, y = p[..., 0] - about[0], p[..., 1] - about[1]
    p[..., 0], p[..., 1] = c * x - s * y + about[0], s * x + c * y + about[1]
    return p
