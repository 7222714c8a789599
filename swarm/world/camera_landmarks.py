"""Landmarks seen by each drone's forward camera: pinhole projection, field of view, occlusion, pixel noise.

Batched over the fleet (no loop over drones). For ``n`` drones and ``M`` known 3-D landmarks (building corners
at ground and roof level, lamp-post tops, delivery markers):

1. every landmark farther than ``max_range_m`` (or nearer than ``min_range_m``) from the camera is dropped
   first, so the cost scales with what is near, not with ``n * M``;
2. the rest is projected through the pinhole camera of :class:`swarm.world.camera.CameraConfig` (mount offset
   and downward pitch on the FLU body; optical frame +x right, +y down, +z forward; focal length and principal
   point as Drake's ``CameraInfo``); only points in front (beyond ``near_m``) landing inside the image remain;
3. each camera-to-landmark segment is tested against every building box (a slab test in the box's own frame,
   the box shrunk by ``occlusion_margin_m`` so a corner is not hidden by its own building);
4. pixel noise (``pixel_sigma_px``) is added to ``(u, v)``, and depth noise growing with the square of the
   depth (a stereo depth camera: ``sigma = depth_sigma_at_1m_m * z^2``; no depth beyond ``max_depth_m``);
   bearings follow from the noisy pixel, the range from the noisy depth along the pixel's ray;
5. each drone keeps its ``max_landmarks`` nearest detections, packed into padded ``(n, K)`` arrays.

By default the frame is computed by the compiled kernels of :mod:`~swarm.world.camera_landmark_kernels`
(scalar loops over drones, landmarks and boxes; the noise still drawn from the Generator passed in, in the same
order), held to the numpy code here (``compiled=False``) by ``tests/test_camera_landmarks_compiled.py``.

:meth:`CameraLandmarks.planar_range_bearing` turns these into the horizontal range-bearing pairs the planar
SLAM consumes (levelled with the roll and pitch the caller gives, e.g. the INS estimate); :func:`planar_scan`
adds the planar ids and keeps one detection per planar landmark.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import numpy as np

from swarm.errors import SwarmInputError
from swarm.world import camera_landmark_kernels as kernels
from swarm.world.camera import CameraConfig


class BoxLike(Protocol):
    """What a building must offer (``swarm.scenario.Building`` does)."""

    center_m: tuple[float, float]
    size_m: tuple[float, float, float]
    yaw_deg: float


class BoxColumns(NamedTuple):
    """:class:`Boxes` as the compiled kernels take it: (B, 2) centre and half sizes, their columns, heights,
    yaw cosine and sine (B,)."""

    center: np.ndarray
    half: np.ndarray
    cx: np.ndarray
    cy: np.ndarray
    hx: np.ndarray
    hy: np.ndarray
    height: np.ndarray
    cos_yaw: np.ndarray
    sin_yaw: np.ndarray


@dataclass(frozen=True)
class Boxes:
    """Building boxes standing on the ground (z from 0 to ``height_m``), as arrays: the one footprint form the
    camera, the legs' contact switches and the crash rules share (the physics keeps general 3-D boxes,
    :class:`swarm.world.fleet_physics.Boxes`, since a :class:`~swarm.world.plant.BoxObstacle` may float).

    Attributes:
        center_m: (B, 2) footprint centres.
        half_size_m: (B, 2) half extents along the box's own x, y.
        height_m: (B,) heights.
        yaw_rad: (B,) footprint rotations about z.
    """

    center_m: np.ndarray
    half_size_m: np.ndarray
    height_m: np.ndarray
    yaw_rad: np.ndarray

    @classmethod
    def from_buildings(cls, buildings: Iterable[BoxLike]) -> Boxes:
        """From objects with ``center_m``, ``size_m`` (x, y, height) and ``yaw_deg`` (scenario buildings)."""
        bs = list(buildings)
        return cls(
            center_m=np.array([b.center_m for b in bs], dtype=float).reshape(-1, 2),
            half_size_m=0.5 * np.array([b.size_m[:2] for b in bs], dtype=float).reshape(-1, 2),
            height_m=np.array([b.size_m[2] for b in bs], dtype=float).reshape(-1),
            yaw_rad=np.radians(np.array([b.yaw_deg for b in bs], dtype=float).reshape(-1)),
        )

    def __len__(self) -> int:
        return len(self.height_m)

    @functools.cached_property
    def cos_yaw(self) -> np.ndarray:
        return np.ascontiguousarray(np.cos(self.yaw_rad), dtype=float)

    @functools.cached_property
    def sin_yaw(self) -> np.ndarray:
        return np.ascontiguousarray(np.sin(self.yaw_rad), dtype=float)

    @functools.cached_property
    def columns(self) -> BoxColumns:
        """The arrays the compiled kernels take, contiguous and computed once."""
        c = np.ascontiguousarray
        center, half = (
            c(self.center_m.reshape(-1, 2), dtype=float),
            c(self.half_size_m.reshape(-1, 2), dtype=float),
        )
        return BoxColumns(center, half, c(center[:, 0]), c(center[:, 1]), c(half[:, 0]), c(half[:, 1]),
                          c(self.height_m.reshape(-1), dtype=float), self.cos_yaw, self.sin_yaw)  # fmt: skip

    def inside(self, points_m: np.ndarray, margin_m: float) -> np.ndarray:
        """(N,) whether each (N, 3) point is inside some box grown by ``margin_m`` (up to its roof plus the margin)."""
        points_m = np.asarray(points_m, dtype=float)
        if len(self) == 0:
            return np.zeros(len(points_m), dtype=bool)
        d = points_m[:, None, :2] - self.center_m[None]
        lx = self.cos_yaw * d[..., 0] + self.sin_yaw * d[..., 1]
        ly = -self.sin_yaw * d[..., 0] + self.cos_yaw * d[..., 1]
        hit = (
            (np.abs(lx) <= self.half_size_m[:, 0] + margin_m)
            & (np.abs(ly) <= self.half_size_m[:, 1] + margin_m)
            & (points_m[:, None, 2] <= self.height_m + margin_m)
        )
        return hit.any(axis=1)

    def corners(self) -> np.ndarray:
        """(8 B, 3): each box's four footprint corners at ground level, then the same four at roof level."""
        sx = np.array([1.0, -1.0, -1.0, 1.0])  # the order of ``swarm.scenario.Building.corners_m``
        sy = np.array([1.0, 1.0, -1.0, -1.0])
        lx = self.half_size_m[:, :1] * sx  # (B, 4)
        ly = self.half_size_m[:, 1:] * sy
        c, s = np.cos(self.yaw_rad)[:, None], np.sin(self.yaw_rad)[:, None]
        x = self.center_m[:, :1] + c * lx - s * ly
        y = self.center_m[:, 1:] + s * lx + c * ly
        ground = np.stack([x, y, np.zeros_like(x)], -1)
        roof = np.stack([x, y, np.broadcast_to(self.height_m[:, None], x.shape)], -1)
        return np.concatenate([ground, roof], axis=1).reshape(-1, 3)


def scene_landmarks(
    boxes: Boxes,
    lamp_posts_xy: np.ndarray | None = None,
    lamp_height_m: float = 4.0,
    markers_xyz: np.ndarray | None = None,
) -> np.ndarray:
    """(M, 3) landmark positions: box corners (ground, roof), lamp-post tops, delivery markers (row = id)."""
    pts = [boxes.corners()]
    if lamp_posts_xy is not None:
        lp = np.asarray(lamp_posts_xy, dtype=float).reshape(-1, 2)
        pts.append(np.column_stack([lp, np.full(len(lp), float(lamp_height_m))]))
    if markers_xyz is not None:
        pts.append(np.asarray(markers_xyz, dtype=float).reshape(-1, 3))
    return np.concatenate(pts, axis=0)


def planar_landmark_ids(ids: np.ndarray, n_boxes: int) -> np.ndarray:
    """Map :func:`scene_landmarks` ids to planar ids: a box's ground and roof corner share one (x, y).

    Box ``b``'s corner ``k`` (ground ``8 b + k`` or roof ``8 b + 4 + k``) becomes ``4 b + k``, the order of the
    env's planar landmark list (every building's four footprint corners, then the extra landmarks); later
    ids shift down by ``4 n_boxes``. Negative ids (padding) stay -1.
    """
    ids = np.asarray(ids)
    corner = ids < 8 * n_boxes
    out = np.where(corner, 4 * (ids // 8) + ids % 4, ids - 4 * n_boxes)
    return np.where(ids < 0, -1, out)


@dataclass(frozen=True)
class CameraLandmarkConfig:
    """The landmark sensor: a camera plus detection limits and noise.

    Attributes:
        camera: Resolution, field of view, mount (default: :class:`CameraConfig`'s 320x240, 60 deg vertical).
        max_range_m: Landmarks beyond this are not detected (and are skipped before any projection).
        min_range_m: Nor nearer than this.
        pixel_sigma_px: Corner localisation noise per image axis.
        depth_sigma_at_1m_m: Depth noise at 1 m; grows with depth squared (stereo: Intel RealSense D435 class,
            about 2 % at 2 m).
        max_depth_m: No depth (range NaN) beyond this; bearings still come.
        max_landmarks: K, the most detections kept per drone (the nearest).
        occlusion_margin_m: Boxes are shrunk by this for the occlusion test.
    """

    camera: CameraConfig = field(default_factory=CameraConfig)
    max_range_m: float = 40.0
    min_range_m: float = 0.3
    pixel_sigma_px: float = 1.0
    depth_sigma_at_1m_m: float = 0.01
    max_depth_m: float = 15.0
    max_landmarks: int = 32
    occlusion_margin_m: float = 0.05

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_range_m) and self.max_range_m > self.min_range_m >= 0.0):
            raise SwarmInputError("camera_landmarks.max_range_m", "need 0 <= min_range_m < max_range_m")
        for name in ("pixel_sigma_px", "depth_sigma_at_1m_m", "max_depth_m", "occlusion_margin_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise SwarmInputError(f"camera_landmarks.{name}", f"must be non-negative, got {v}")
        if self.max_landmarks < 1:
            raise SwarmInputError("camera_landmarks.max_landmarks", "must be at least 1")

    @property
    def bearing_sigma_rad(self) -> float:
        """Bearing noise at the image centre: one pixel sigma over the focal length."""
        return self.pixel_sigma_px / self.camera.focal_px

    def range_sigma_m(self, range_m: np.ndarray) -> np.ndarray:
        """Range noise at ``range_m`` (depth noise, to first order along the ray)."""
        r = np.asarray(range_m, dtype=float)
        return self.depth_sigma_at_1m_m * r * r


@dataclass(frozen=True)
class CameraLandmarks:
    """One frame of every drone, padded to ``K`` columns (entries where ``valid`` is False are filler).

    Attributes:
        ids: (n, K) landmark index (row of the landmark array), -1 where not valid.
        u_px: (n, K) image column of the detection (noisy).
        v_px: (n, K) image row (noisy).
        azimuth_rad: (n, K) bearing in the body frame from the camera centre, CCW from body x (forward).
        elevation_rad: (n, K) elevation in the body frame, up positive.
        range_m: (n, K) camera centre to landmark from the depth (NaN: beyond ``max_depth_m``).
        valid: (n, K) detections.
        mount_xyz_m: Camera centre in the body frame (to refer these to the body origin).
    """

    ids: np.ndarray
    u_px: np.ndarray
    v_px: np.ndarray
    azimuth_rad: np.ndarray
    elevation_rad: np.ndarray
    range_m: np.ndarray
    valid: np.ndarray
    mount_xyz_m: tuple[float, float, float]

    def body_vectors(self) -> np.ndarray:
        """(n, K, 3) landmark position in the body frame, relative to the body origin (NaN without range)."""
        ce = np.cos(self.elevation_rad)
        unit = np.stack(
            [ce * np.cos(self.azimuth_rad), ce * np.sin(self.azimuth_rad), np.sin(self.elevation_rad)], -1
        )
        return np.asarray(self.mount_xyz_m, dtype=float) + self.range_m[..., None] * unit

    def planar_range_bearing(self, roll_pitch_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Horizontal range (m) and bearing (rad, CCW from the heading) of each detection from the body origin.

        The body-frame vectors are levelled with the given ``(n, 2)`` roll and pitch (ZYX), i.e. expressed in
        the yaw-only frame the planar SLAM works in. Entries without range give NaN range (bearing kept,
        from the camera centre).
        """
        rp = np.asarray(roll_pitch_rad, dtype=float).reshape(-1, 2)
        cr, sr = np.cos(rp[:, 0])[:, None], np.sin(rp[:, 0])[:, None]
        cp, sp = np.cos(rp[:, 1])[:, None], np.sin(rp[:, 1])[:, None]
        d = self.body_vectors()
        no_range = ~np.isfinite(self.range_m)
        ce = np.cos(self.elevation_rad)
        unit = np.stack(
            [ce * np.cos(self.azimuth_rad), ce * np.sin(self.azimuth_rad), np.sin(self.elevation_rad)], -1
        )
        d = np.where(no_range[..., None], unit, d)  # direction only
        x, y, z = d[..., 0], d[..., 1], d[..., 2]
        # R_level = Ry(pitch) Rx(roll): first roll about x, then pitch about y
        y1 = cr * y - sr * z
        z1 = sr * y + cr * z
        xl = cp * x + sp * z1
        yl = y1
        rng = np.where(no_range, np.nan, np.hypot(xl, yl))
        brg = np.arctan2(yl, xl)
        return np.where(self.valid, rng, np.nan), np.where(self.valid, brg, np.nan)


@functools.lru_cache(maxsize=64)
def _R_BC(cam: CameraConfig) -> np.ndarray:
    """``cam.R_BC()``, computed once per camera (read-only)."""
    R = np.ascontiguousarray(cam.R_BC(), dtype=float)
    R.flags.writeable = False
    return R


def segments_blocked(start: np.ndarray, end: np.ndarray, boxes: Boxes, margin_m: float = 0.0) -> np.ndarray:
    """(P,) whether each segment ``start -> end`` ((P, 3) each) passes through any box (shrunk by margin).

    Broad phase over all segment-box pairs (chunked): the box's footprint circle against the segment's 2-D
    closest point, and the segment's lowest point against the roof. Narrow phase on the surviving pairs only:
    a slab test in the box's own frame.
    """
    start = np.asarray(start, dtype=float).reshape(-1, 3)
    end = np.asarray(end, dtype=float).reshape(-1, 3)
    P, B = len(start), len(boxes)
    out = np.zeros(P, dtype=bool)
    if B == 0 or P == 0:
        return out
    radius2 = np.sum(boxes.half_size_m**2, axis=1)
    chunk = max(1, 2_000_000 // B)
    seg_i, box_i = [], []
    for a in range(0, P, chunk):
        o = start[a : a + chunk, :2]
        d = end[a : a + chunk, :2] - o
        dd = np.maximum(np.einsum("pk,pk->p", d, d), 1e-18)
        rel = boxes.center_m[None, :, :] - o[:, None, :]  # (p, B, 2)
        t = np.clip(np.einsum("pbk,pk->pb", rel, d) / dd[:, None], 0.0, 1.0)
        gap = rel - t[..., None] * d[:, None, :]
        near = np.einsum("pbk,pbk->pb", gap, gap) <= radius2[None, :]
        low = np.minimum(start[a : a + chunk, 2], end[a : a + chunk, 2])
        near &= low[:, None] < boxes.height_m[None, :] - margin_m
        pi, bi = np.nonzero(near)
        seg_i.append(pi + a)
        box_i.append(bi)
    pi, bi = np.concatenate(seg_i), np.concatenate(box_i)
    if len(pi) == 0:
        return out
    c, s = boxes.cos_yaw[bi], boxes.sin_yaw[bi]
    o = start[pi]
    d = end[pi] - o
    ox, oy = o[:, 0] - boxes.center_m[bi, 0], o[:, 1] - boxes.center_m[bi, 1]
    o_loc = np.column_stack([c * ox + s * oy, -s * ox + c * oy, o[:, 2]])
    d_loc = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]])
    hi = np.column_stack([boxes.half_size_m[bi] - margin_m, boxes.height_m[bi] - margin_m])
    lo = np.column_stack([-(boxes.half_size_m[bi] - margin_m), np.full(len(bi), margin_m)])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - o_loc) / d_loc
        t2 = (hi - o_loc) / d_loc
    parallel = d_loc == 0.0
    inside = (o_loc >= lo) & (o_loc <= hi)
    tmin = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2)).max(axis=1)
    tmax = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2)).min(axis=1)
    hit = (tmax >= np.maximum(tmin, 0.0)) & (tmin <= 1.0) & np.all(hi > lo, axis=1)
    out[pi[hit]] = True
    return out


def observe_landmarks(
    config: CameraLandmarkConfig,
    landmarks_m: np.ndarray,
    boxes: Boxes,
    position_m: np.ndarray,
    R_world_body: np.ndarray,
    rng: np.random.Generator,
    *,
    compiled: bool = True,
) -> CameraLandmarks:
    """One camera frame for every drone (true pose in, noisy detections out).

    Args:
        config: The sensor.
        landmarks_m: (M, 3) world landmark positions (row = id).
        boxes: Occluding buildings.
        position_m: (n, 3) true body positions.
        R_world_body: (n, 3, 3) true body -> world rotations.
        rng: Source of the pixel and depth noise.
        compiled: Run the compiled kernels of :mod:`~swarm.world.camera_landmark_kernels` (default), or the numpy
            code (the reference they are held to). Both draw the same noise from ``rng`` in the same order.
    """
    cam = config.camera
    L = np.asarray(landmarks_m, dtype=float).reshape(-1, 3)
    p = np.asarray(position_m, dtype=float).reshape(-1, 3)
    R = np.asarray(R_world_body, dtype=float).reshape(-1, 3, 3)
    n, K = len(p), config.max_landmarks
    mount = np.asarray(cam.mount_xyz_m, dtype=float)
    R_BC = _R_BC(cam)
    R_wc = R @ R_BC
    centre = p + R @ mount
    if compiled:
        return _observe_compiled(config, L, boxes, centre, R_wc, R_BC, n, rng)
    # 1. range cull (the only n x M pass)
    diff = L[None, :, :] - centre[:, None, :]
    dist2 = np.einsum("nmk,nmk->nm", diff, diff)
    di, li = np.nonzero((dist2 <= config.max_range_m**2) & (dist2 >= config.min_range_m**2))
    # 2. projection, in front and inside the image
    d_c = np.einsum("pji,pj->pi", R_wc[di], diff[di, li])
    f = cam.focal_px
    cx, cy = cam.center_px
    zc = d_c[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = f * d_c[:, 0] / zc + cx
        v = f * d_c[:, 1] / zc + cy
    keep = (zc > cam.near_m) & _in_image(u, v, cam)
    di, li, u, v, zc = di[keep], li[keep], u[keep], v[keep], zc[keep]
    # 3. occlusion by the buildings
    blocked = segments_blocked(centre[di], L[li], boxes, config.occlusion_margin_m)
    di, li, u, v, zc = di[~blocked], li[~blocked], u[~blocked], v[~blocked], zc[~blocked]
    # 4. noise
    m = len(di)
    u = u + config.pixel_sigma_px * rng.standard_normal(m)
    v = v + config.pixel_sigma_px * rng.standard_normal(m)
    z_noisy = zc + config.depth_sigma_at_1m_m * zc * zc * rng.standard_normal(m)
    inside = _in_image(u, v, cam)
    di, li, u, v, zc, z_noisy = di[inside], li[inside], u[inside], v[inside], zc[inside], z_noisy[inside]
    ray_c = np.column_stack([(u - cx) / f, (v - cy) / f, np.ones(len(u))])
    ray_b = ray_c @ R_BC.T
    az = np.arctan2(ray_b[:, 1], ray_b[:, 0])
    el = np.arctan2(ray_b[:, 2], np.hypot(ray_b[:, 0], ray_b[:, 1]))
    rng_m = np.where(zc <= config.max_depth_m, z_noisy * np.linalg.norm(ray_c, axis=1), np.nan)
    # 5. the K nearest per drone, padded
    order = np.lexsort((dist2[di, li], di))
    di, li, u, v, az, el, rng_m = (a[order] for a in (di, li, u, v, az, el, rng_m))
    first = np.searchsorted(di, np.arange(n))
    col = np.arange(len(di)) - first[di]
    ok = col < K
    out = {k: np.full((n, K), np.nan) for k in ("u", "v", "az", "el", "r")}
    ids = np.full((n, K), -1, dtype=int)
    valid = np.zeros((n, K), dtype=bool)
    rows, cols = di[ok], col[ok]
    ids[rows, cols] = li[ok]
    valid[rows, cols] = True
    for key, vals in (("u", u), ("v", v), ("az", az), ("el", el), ("r", rng_m)):
        out[key][rows, cols] = vals[ok]
    return CameraLandmarks(
        ids=ids,
        u_px=out["u"],
        v_px=out["v"],
        azimuth_rad=out["az"],
        elevation_rad=out["el"],
        range_m=out["r"],
        valid=valid,
        mount_xyz_m=tuple(float(x) for x in mount),
    )


def _in_image(u: np.ndarray, v: np.ndarray, cam: CameraConfig) -> np.ndarray:
    """Pixel centres run 0..width-1; a point within half a pixel of the border is still imaged."""
    return (u >= -0.5) & (u <= cam.width - 0.5) & (v >= -0.5) & (v <= cam.height - 0.5)


def _observe_compiled(config, L, boxes, centre, R_wc, R_BC, n, rng) -> CameraLandmarks:
    """:func:`observe_landmarks` in the compiled kernels (the same steps and the same noise draws)."""
    cam = config.camera
    f = float(cam.focal_px)
    cx, cy = (float(c) for c in cam.center_px)
    mg = float(config.occlusion_margin_m)
    b = boxes.columns
    di, li, vals = kernels.candidates(
        np.ascontiguousarray(L), np.ascontiguousarray(centre), np.ascontiguousarray(R_wc),
        config.min_range_m**2, config.max_range_m**2, f, cx, cy, float(cam.near_m), float(cam.width),
        float(cam.height), b.cx, b.cy, b.hx, b.hy, b.height, b.cos_yaw, b.sin_yaw, mg,
    )  # fmt: skip
    m = len(di)
    noise = np.empty((3, m))  # as the numpy path: u, then v, then the depth
    for row in noise:
        row[:] = rng.standard_normal(m)
    K = config.max_landmarks
    ids = np.empty((n, K), dtype=np.int64)
    valid = np.empty((n, K), dtype=bool)
    u, v, az, el, r = (np.empty((n, K)) for _ in range(5))
    kernels.finish(n, di, li, vals, noise, float(config.pixel_sigma_px), float(config.depth_sigma_at_1m_m), f, cx,
                   cy, float(cam.width), float(cam.height), R_BC,
                   float(config.max_depth_m), ids, u, v, az, el, r, valid)  # fmt: skip
    return CameraLandmarks(
        ids=ids, u_px=u, v_px=v, azimuth_rad=az, elevation_rad=el, range_m=r, valid=valid,
        mount_xyz_m=tuple(float(x) for x in cam.mount_xyz_m),
    )  # fmt: skip


def planar_scan(
    frame: CameraLandmarks,
    roll_pitch_rad: np.ndarray,
    drop: np.ndarray,
    n_boxes: int,
    *,
    compiled: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The planar scan the SLAM consumes: ``(n, K)`` range, bearing, valid and planar id of each detection.

    :meth:`CameraLandmarks.planar_range_bearing` levelled with ``roll_pitch_rad`` ``(n, 2)``; detections that
    are not valid, have no range or are in ``drop`` ``(n, K)`` (missed) are left out (range and bearing 0, id
    -1); ids become :func:`planar_landmark_ids` and of several detections of one planar landmark (a ground and
    a roof corner) only the first (in column order) is kept. ``compiled=False``: the numpy reference.
    """
    rp = np.ascontiguousarray(np.asarray(roll_pitch_rad, dtype=float).reshape(-1, 2))
    drop = np.asarray(drop, dtype=bool)
    if compiled:
        shape = frame.valid.shape
        r, b = np.empty(shape), np.empty(shape)
        valid, ids = np.empty(shape, dtype=bool), np.empty(shape, dtype=np.int64)
        kernels.planar_scan(frame.azimuth_rad, frame.elevation_rad, frame.range_m, frame.valid,
                            np.asarray(frame.ids, dtype=np.int64), np.asarray(frame.mount_xyz_m, dtype=float), rp,
                            drop, int(n_boxes), r, b, valid, ids)  # fmt: skip
        return r, b, valid, ids
    rng_m, brg = frame.planar_range_bearing(rp)
    valid = frame.valid & np.isfinite(rng_m) & ~drop
    ids = planar_landmark_ids(frame.ids, n_boxes)
    # the same planar landmark seen at ground and roof level: keep one (the first) per drone
    order = np.argsort(np.where(valid, ids, 1 << 30), axis=1, kind="stable")
    sid = np.take_along_axis(np.where(valid, ids, -1), order, axis=1)
    dup = np.zeros_like(valid)
    dup_sorted = np.zeros_like(sid, dtype=bool)
    dup_sorted[:, 1:] = (sid[:, 1:] == sid[:, :-1]) & (sid[:, 1:] >= 0)
    np.put_along_axis(dup, order, dup_sorted, axis=1)
    valid &= ~dup
    return np.where(valid, rng_m, 0.0), np.where(valid, brg, 0.0), valid, np.where(valid, ids, -1)
