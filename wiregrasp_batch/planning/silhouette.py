"""XY projection, rasterisation and outward offset of the silhouette (paper III.B-C). Pure.

Bitmap convention (equations 3-6): column X' = (x - x_c) s + W/2, row Y' = H - ((y - y_c) s + H/2),
integer pixel coordinates are pixel centres (as in OpenCV's drawing functions).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

_SHIFT = 4  # fixed-point bits for sub-pixel triangle vertices in cv2.fillPoly


@dataclass(frozen=True)
class BitmapFrame:
    """Mapping between part-frame XY (m) and bitmap pixels.

    Attributes
    ----------
    width_px, height_px : int
        Bitmap size W, H.
    scale_px_per_m : float
        Scale s, pixels per metre.
    center_m : (2,) tuple of float
        (x_c, y_c), the part-frame point at the bitmap centre, m.
    """

    width_px: int
    height_px: int
    scale_px_per_m: float
    center_m: tuple

    def to_px(self, xy) -> np.ndarray:
        """(n, 2) m -> (n, 2) float pixel (column, row)."""
        xy = np.asarray(xy, dtype=np.float64)
        s, (xc, yc) = self.scale_px_per_m, self.center_m
        col = (xy[..., 0] - xc) * s + self.width_px / 2
        row = self.height_px - ((xy[..., 1] - yc) * s + self.height_px / 2)
        return np.stack([col, row], axis=-1)

    def to_world(self, px) -> np.ndarray:
        """(n, 2) pixel (column, row) -> (n, 2) part-frame XY, m."""
        px = np.asarray(px, dtype=np.float64)
        s, (xc, yc) = self.scale_px_per_m, self.center_m
        x = (px[..., 0] - self.width_px / 2) / s + xc
        y = (self.height_px - px[..., 1] - self.height_px / 2) / s + yc
        return np.stack([x, y], axis=-1)

    @property
    def pixel_m(self) -> float:
        """Size of one pixel, m."""
        return 1.0 / self.scale_px_per_m


def choose_frame(xy_bounds, offset_m: float, bitmap_size_px: int,
                 pixels_per_mm: float | None = None, fill: float = 0.8) -> BitmapFrame:
    """Frame centred on the XY bounding box; by default the part plus offset fills ``fill``.

    Parameters
    ----------
    xy_bounds : (2, 2) float
        [[xmin, ymin], [xmax, ymax]] of the part, m.
    offset_m : float
        Outward offset that must fit in the bitmap too, m.
    """
    b = np.asarray(xy_bounds, dtype=np.float64)
    span = float(np.max(b[1] - b[0])) + 2.0 * offset_m
    if pixels_per_mm is None:
        s = fill * bitmap_size_px / span
    else:
        s = pixels_per_mm * 1e3
    c = 0.5 * (b[0] + b[1])
    return BitmapFrame(bitmap_size_px, bitmap_size_px, float(s), (float(c[0]), float(c[1])))


def rasterize(triangles_xy, frame: BitmapFrame) -> np.ndarray:
    """Fill every projected triangle into a binary silhouette.

    Parameters
    ----------
    triangles_xy : (n, 3, 2) float
        Triangles projected on XY, m.

    Returns
    -------
    (H, W) uint8
        255 inside the silhouette, 0 outside.
    """
    img = np.zeros((frame.height_px, frame.width_px), np.uint8)
    px = frame.to_px(np.asarray(triangles_xy, dtype=np.float64))
    pts = np.round(px * (1 << _SHIFT)).astype(np.int32)
    # One call per triangle: a single fillPoly over many polygons uses the even-odd rule, and
    # the top and bottom faces of a solid, stacked in projection, would cancel out.
    for tri in pts:
        cv2.fillConvexPoly(img, tri, 255, lineType=cv2.LINE_8, shift=_SHIFT)
    return img


def offset_silhouette(img: np.ndarray, offset_px: float, method: str = "exact") -> np.ndarray:
    """Grow the silhouette outward by ``offset_px`` pixels.

    Parameters
    ----------
    img : (H, W) uint8
        Binary silhouette (non-zero inside).
    offset_px : float
        Offset radius, pixels.
    method : str
        'exact': every pixel within Euclidean distance ``offset_px`` of the silhouette;
        'iterative': the paper's round(offset_px) repeated 3x3 dilations (a square element,
        so corners grow by up to sqrt(2) x the offset diagonally).

    Returns
    -------
    (H, W) uint8
        255 inside the offset region.
    """
    inside = img > 0
    if method == "iterative":
        n = int(round(offset_px))
        out = cv2.dilate(inside.astype(np.uint8) * 255, np.ones((3, 3), np.uint8), iterations=n)
        return out
    if method != "exact":
        raise ValueError(f"unknown dilation method {method!r}")
    background = np.where(inside, 0, 255).astype(np.uint8)
    dist = cv2.distanceTransform(background, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.where(dist <= offset_px, 255, 0).astype(np.uint8)


def silhouette_centroid_px(img: np.ndarray) -> np.ndarray:
    """(2,) area centroid (column, row) of a binary silhouette, pixels."""
    rows, cols = np.nonzero(img)
    return np.array([cols.mean(), rows.mean()], dtype=np.float64)
