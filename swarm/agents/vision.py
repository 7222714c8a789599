"""Vision (paper section 2.2): Canny edges stage by stage, and the wall distance from edges.

:func:`canny_stages` spells out every step the paper lists, on a grey image ``f(u, v)``:

1. Gaussian smoothing ``gr = G_a * f`` (eq. 2) with, mending the paper's typos in eq. 3,
   ``G_a(u, v) = 1 / (2 pi sigma^2) exp(-(u^2 + v^2) / (2 sigma^2))`` (sampled on ``|u|, |v| <= ceil(3 sigma)``
   and renormalised to sum 1);
2. the gradient ``gr_u, gr_v`` (3x3 Sobel, as ``cv2.Canny``), its magnitude ``M = sqrt(gr_u^2 + gr_v^2)``
   (eq. 4) and direction ``theta = atan2(gr_v, gr_u)`` (eq. 5);
3. the thresholded magnitude ``M_T = M if M > T else 0`` with ``T = low`` (eq. 6);
4. non-maximum suppression along the gradient direction (quantised to 0/45/90/135 degrees);
5. the double threshold: strong ``M > high``, weak ``low < M <= high``;
6. hysteresis: weak pixels 8-connected to a strong pixel are kept.

The final map agrees with ``cv2.Canny(smoothed_uint8, low, high, L2gradient=True)`` (the fast path the drones
use), which applies steps 2-6 to an already smoothed 8-bit image.

:func:`wall_distance` finds the floor-wall boundary in an edge map (scanning each column up from the bottom
to its first edge) and turns its row into a distance with the camera height and intrinsics; for a camera
pitched down by ``pitch``, ``d = h / tan(pitch + atan((v_b - c_y) / f))`` (level: ``d = h f / (v_b - c_y)``).
The behaviour that flies on it is the final approach to a wall-mounted delivery point
(:mod:`swarm.agents.facade_approach`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from swarm.errors import SwarmInputError

TAN_22_5 = np.tan(np.pi / 8.0)
TAN_67_5 = np.tan(3.0 * np.pi / 8.0)


@dataclass(frozen=True)
class CannyStages:
    """Every stage of :func:`canny_stages` (arrays of the image's shape)."""

    smoothed: np.ndarray  # gr (float, 0..255), eq. 2-3
    smoothed_u8: np.ndarray  # gr rounded to 8 bits (the input of the gradient and of cv2.Canny)
    grad_u: np.ndarray  # d gr / d u (columns)
    grad_v: np.ndarray  # d gr / d v (rows)
    magnitude: np.ndarray  # M, eq. 4
    direction: np.ndarray  # theta (rad), eq. 5
    thresholded: np.ndarray  # M_T, eq. 6 (T = low)
    nms: np.ndarray  # bool: local maxima along the gradient with M > low
    strong: np.ndarray  # bool: NMS and M > high
    weak: np.ndarray  # bool: NMS and low < M <= high
    edges: np.ndarray  # bool: after hysteresis


def gaussian_kernel(sigma: float) -> np.ndarray:
    """The 2-D Gaussian of eq. 3 (typos mended), sampled on ``[-ceil(3 sigma), ceil(3 sigma)]^2``, sum 1."""
    if not sigma > 0:
        raise SwarmInputError("sigma", f"must be positive, got {sigma}")
    r = int(np.ceil(3.0 * sigma))
    u = np.arange(-r, r + 1, dtype=float)
    uu, vv = np.meshgrid(u, u, indexing="xy")
    g = np.exp(-(uu**2 + vv**2) / (2.0 * sigma**2)) / (2.0 * np.pi * sigma**2)
    return g / g.sum()


def to_gray(image: np.ndarray) -> np.ndarray:
    """A float grey image (0..255) from grey or RGB(A) input (ITU-R BT.601 weights, as OpenCV)."""
    img = np.asarray(image)
    if img.ndim == 3:
        if img.shape[2] not in (3, 4):
            raise SwarmInputError("image", f"expected 1, 3 or 4 channels, got {img.shape[2]}")
        img = img[..., :3].astype(float) @ np.array([0.299, 0.587, 0.114])
    elif img.ndim != 2:
        raise SwarmInputError("image", f"expected a 2-D or 3-D array, got {img.ndim}-D")
    img = img.astype(float)
    if img.size and img.max() <= 1.0 and np.asarray(image).dtype.kind == "f":
        img = img * 255.0
    return img


def smooth(image: np.ndarray, sigma: float) -> np.ndarray:
    """Eq. 2: convolve with the Gaussian of eq. 3 (reflect-101 borders, like OpenCV's default)."""
    return ndimage.convolve(to_gray(image), gaussian_kernel(sigma), mode="mirror")


def sobel(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """3x3 Sobel derivatives ``(d/du, d/dv)`` with replicated borders (as ``cv2.Canny``)."""
    p = np.pad(np.asarray(image, dtype=float), 1, mode="edge")
    gu = (p[:-2, 2:] + 2 * p[1:-1, 2:] + p[2:, 2:]) - (p[:-2, :-2] + 2 * p[1:-1, :-2] + p[2:, :-2])
    gv = (p[2:, :-2] + 2 * p[2:, 1:-1] + p[2:, 2:]) - (p[:-2, :-2] + 2 * p[:-2, 1:-1] + p[:-2, 2:])
    return gu, gv


def non_maximum_suppression(mag: np.ndarray, gu: np.ndarray, gv: np.ndarray, low: float) -> np.ndarray:
    """Keep pixels with ``M > low`` that are maxima along the quantised gradient direction.

    Ties are broken as OpenCV does (strictly greater than the "previous" neighbour, at least the "next" one
    horizontally and vertically; strictly greater than both diagonally).
    """
    m = np.pad(mag, 1, mode="constant")
    c = m[1:-1, 1:-1]
    ax, ay = np.abs(gu), np.abs(gv)
    horiz = ay < TAN_22_5 * ax
    vert = ay > TAN_67_5 * ax
    diag = ~(horiz | vert)
    same_sign = (gu * gv) >= 0  # gradient along (+u, +v) or (-u, -v): compare up-left and down-right
    keep = np.zeros(mag.shape, dtype=bool)
    keep |= horiz & (c > m[1:-1, :-2]) & (c >= m[1:-1, 2:])
    keep |= vert & (c > m[:-2, 1:-1]) & (c >= m[2:, 1:-1])
    keep |= diag & same_sign & (c > m[:-2, :-2]) & (c > m[2:, 2:])
    keep |= diag & ~same_sign & (c > m[:-2, 2:]) & (c > m[2:, :-2])
    return keep & (mag > low)


def hysteresis(strong: np.ndarray, weak: np.ndarray) -> np.ndarray:
    """Weak pixels 8-connected (through weak pixels) to a strong one, plus the strong ones."""
    cand = strong | weak
    labels, n = ndimage.label(cand, structure=np.ones((3, 3), dtype=int))
    if n == 0:
        return np.zeros_like(strong)
    has_strong = np.zeros(n + 1, dtype=bool)
    has_strong[np.unique(labels[strong])] = True
    has_strong[0] = False
    return has_strong[labels]


def canny_stages(image: np.ndarray, sigma: float, low: float, high: float) -> CannyStages:
    """Run Canny stage by stage (see the module docstring); thresholds are on the Sobel magnitude."""
    if not 0 <= low <= high:
        raise SwarmInputError("low/high", f"need 0 <= low <= high, got low={low}, high={high}")
    gr = smooth(image, sigma)
    gr8 = np.clip(np.rint(gr), 0, 255).astype(np.uint8)
    gu, gv = sobel(gr8)
    mag = np.hypot(gu, gv)
    theta = np.arctan2(gv, gu)
    thresholded = np.where(mag > low, mag, 0.0)
    nms = non_maximum_suppression(mag, gu, gv, low)
    strong = nms & (mag > high)
    weak = nms & ~strong
    return CannyStages(gr, gr8, gu, gv, mag, theta, thresholded, nms, strong, weak, hysteresis(strong, weak))


def smooth_separable(image: np.ndarray, sigma: float) -> np.ndarray:
    """:func:`smooth` as two 1-D passes (``cv2.sepFilter2D``): the sampled, renormalised 2-D Gaussian of eq. 3
    is the outer product of the renormalised 1-D one, so the result is the same to rounding (~1e-12), at a
    fraction of the cost."""
    import cv2

    if not sigma > 0:
        raise SwarmInputError("sigma", f"must be positive, got {sigma}")
    r = int(np.ceil(3.0 * sigma))
    g = np.exp(-(np.arange(-r, r + 1, dtype=float) ** 2) / (2.0 * sigma**2))
    g /= g.sum()
    return cv2.sepFilter2D(to_gray(image), cv2.CV_64F, g, g, borderType=cv2.BORDER_REFLECT_101)


def canny_cv2(image: np.ndarray, sigma: float, low: float, high: float) -> np.ndarray:
    """The fast path: the same smoothing (:func:`smooth_separable`), then ``cv2.Canny(..., L2gradient=True)``;
    a bool edge map."""
    import cv2

    gr8 = np.clip(np.rint(smooth_separable(image, sigma)), 0, 255).astype(np.uint8)
    return cv2.Canny(gr8, low, high, apertureSize=3, L2gradient=True) > 0


def edge_f1(pred: np.ndarray, ref: np.ndarray) -> float:
    """Pixel F1 score of an edge map against a reference (1.0 when both are empty)."""
    p, r = np.asarray(pred, bool), np.asarray(ref, bool)
    tp = np.sum(p & r)
    denom = p.sum() + r.sum()
    return 1.0 if denom == 0 else float(2 * tp / denom)


def floor_boundary_row(edges: np.ndarray, *, min_columns: float = 0.3) -> float | None:
    """Row of the floor-wall boundary: median over columns of the lowest edge pixel (None if unclear).

    A step between rows ``v`` and ``v + 1`` gives a Canny edge on row ``v`` (non-maximum suppression keeps the
    upper of two equal responses), so the boundary is reported at ``v + 0.5``.

    Args:
        edges: Bool edge map.
        min_columns: Fraction of columns that must show an edge.
    """
    e = np.asarray(edges, bool)
    h, w = e.shape
    has = e.any(axis=0)
    if has.sum() < min_columns * w:
        return None
    lowest = h - 1 - np.argmax(e[::-1, :], axis=0)
    return float(np.median(lowest[has])) + 0.5


def distance_from_row(
    v_boundary: float, *, camera_height_m: float, focal_px: float, c_y: float, pitch_rad: float = 0.0
) -> float | None:
    """Ground distance to a floor point seen at image row ``v_boundary`` (None above the horizon)."""
    depression = pitch_rad + np.arctan2(v_boundary - c_y, focal_px)
    if depression <= 1e-6:
        return None
    return float(camera_height_m / np.tan(depression))


def wall_distance(
    edges: np.ndarray, *, camera_height_m: float, focal_px: float, c_y: float, pitch_rad: float = 0.0
) -> float | None:
    """Distance (m) to the wall from an edge map, the camera height and intrinsics (None if not found)."""
    v = floor_boundary_row(edges)
    if v is None:
        return None
    return distance_from_row(
        v, camera_height_m=camera_height_m, focal_px=focal_px, c_y=c_y, pitch_rad=pitch_rad
    )
