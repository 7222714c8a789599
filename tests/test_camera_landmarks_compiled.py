"""The compiled camera-landmark frame and planar scan against their numpy reference paths.

Both paths take the same steps (range cull, projection, occlusion by the boxes, noise, the K nearest; levelling,
planar ids, one detection per planar landmark) and draw the same noise from the Generator in the same order, so
they must agree exactly in what is detected (ids, valid, the Generator's state afterwards) and to rounding in
the values (held to 1e-9 px / rad / m; a wrong occlusion, a lost noise draw or a misordered pixel is off by far
more).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from swarm.world.camera import CameraConfig
from swarm.world.camera_landmarks import (
    Boxes,
    CameraLandmarkConfig,
    observe_landmarks,
    planar_scan,
    scene_landmarks,
)
from swarm.world.plant import rpy_to_rotation

FIELDS = ("u_px", "v_px", "azimuth_rad", "elevation_rad", "range_m")


def city(rng, n_boxes=12):
    bs = [
        SimpleNamespace(
            center_m=tuple(rng.uniform(-40, 40, 2)),
            size_m=(*rng.uniform(4, 12, 2), rng.uniform(3, 20)),
            yaw_deg=float(rng.uniform(-45, 45)),
        )
        for _ in range(n_boxes)
    ]
    boxes = Boxes.from_buildings(bs)
    lamps = rng.uniform(-45, 45, (30, 2))
    markers = np.column_stack([rng.uniform(-45, 45, (10, 2)), np.zeros(10)])
    return boxes, scene_landmarks(boxes, lamps, markers_xyz=markers)


def fleet(rng, n):
    pos = np.column_stack([rng.uniform(-45, 45, (n, 2)), rng.uniform(1.0, 25.0, n)])
    rpy = np.column_stack([rng.normal(0, 0.15, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    return pos, rpy


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_compiled_frame_equals_numpy(seed):
    rng = np.random.default_rng(seed)
    boxes, lms = city(rng)
    pos, rpy = fleet(rng, 40)
    R = rpy_to_rotation(rpy)
    cfg = CameraLandmarkConfig(
        camera=CameraConfig(width=320, height=240, mount_xyz_m=(0.1, 0.0, -0.03), mount_pitch_rad=0.17),
        max_landmarks=12,
    )
    g1, g2 = np.random.default_rng(100 + seed), np.random.default_rng(100 + seed)
    a = observe_landmarks(cfg, lms, boxes, pos, R, g1, compiled=False)
    b = observe_landmarks(cfg, lms, boxes, pos, R, g2, compiled=True)
    np.testing.assert_array_equal(b.ids, a.ids)
    np.testing.assert_array_equal(b.valid, a.valid)
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        np.testing.assert_array_equal(np.isnan(y), np.isnan(x), err_msg=name)
        np.testing.assert_allclose(y[~np.isnan(y)], x[~np.isnan(x)], rtol=0, atol=1e-9, err_msg=name)
    assert b.mount_xyz_m == a.mount_xyz_m
    assert g1.random() == g2.random()  # the same number of draws
    # The case exercised what it claims: many detections, some drones full (K), some ranges beyond max depth,
    # and the buildings hide landmarks.
    assert a.valid.sum() > 100 and (a.valid.sum(axis=1) == cfg.max_landmarks).any()
    assert np.isnan(a.range_m[a.valid]).any() and np.isfinite(a.range_m[a.valid]).any()
    open_sky = observe_landmarks(cfg, lms, Boxes.from_buildings([]), pos, R, np.random.default_rng(0))
    assert open_sky.valid.sum() > a.valid.sum()
    # A second frame from the same Generators (the noise continues from the same state).
    a2 = observe_landmarks(cfg, lms, boxes, pos + 1.0, R, g1, compiled=False)
    b2 = observe_landmarks(cfg, lms, boxes, pos + 1.0, R, g2, compiled=True)
    np.testing.assert_array_equal(b2.ids, a2.ids)
    np.testing.assert_allclose(np.nan_to_num(b2.u_px), np.nan_to_num(a2.u_px), rtol=0, atol=1e-9)


def test_compiled_planar_scan_equals_numpy():
    rng = np.random.default_rng(5)
    boxes, lms = city(rng, 8)
    pos, rpy = fleet(rng, 60)
    cfg = CameraLandmarkConfig(max_landmarks=24, max_depth_m=25.0)
    frame = observe_landmarks(cfg, lms, boxes, pos, rpy_to_rotation(rpy), rng)
    drop = rng.random(frame.valid.shape) < 0.2
    rp = rpy[:, :2] + rng.normal(0, 0.01, (len(pos), 2))  # levelled with an attitude estimate
    want = planar_scan(frame, rp, drop, len(boxes), compiled=False)
    got = planar_scan(frame, rp, drop, len(boxes), compiled=True)
    for name, x, y in zip(("range", "bearing", "valid", "ids"), want, got):
        if x.dtype == bool or np.issubdtype(x.dtype, np.integer):
            np.testing.assert_array_equal(y, x, err_msg=name)
        else:
            np.testing.assert_allclose(y, x, rtol=0, atol=1e-9, err_msg=name)
    valid, ids = want[2], want[3]
    # Exercised: drops, detections without depth, and a ground and a roof corner of one planar landmark.
    assert (frame.valid & drop).any() and (frame.valid & np.isnan(frame.range_m) & ~drop).any()
    seen = frame.valid & ~drop & np.isfinite(frame.range_m)
    assert seen.sum() > valid.sum() > 50
    # One detection per planar landmark and drone; invalid entries are zero with id -1.
    for row, v in zip(ids, valid):
        assert len(set(row[v].tolist())) == v.sum()
    assert np.all(ids[~valid] == -1) and np.all(want[0][~valid] == 0.0)
