"""Navigation sensors: BMI088 IMU defaults and the batched IMU, barometer and magnetometer statistics, and the
camera landmark sensor's projection, field of view, occlusion, noise and packing against hand computations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.errors import SwarmInputError
from swarm.world.barometer import Barometer, BarometerConfig
from swarm.world.camera import CameraConfig
from swarm.world.camera_landmarks import (
    Boxes,
    CameraLandmarkConfig,
    observe_landmarks,
    planar_landmark_ids,
    scene_landmarks,
    segments_blocked,
)
from swarm.world.magnetometer import Magnetometer, MagnetometerConfig
from swarm.world.sensors import ImuArray, ImuConfig, ImuModel

G = 9.80665


# ----- IMU ------------------------------------------------------------------------------------------------
def test_imu_defaults_are_the_bmi088_data_sheet_figures():
    c = ImuConfig()
    assert c.accel_noise_density == pytest.approx(175e-6 * G)  # 175 ug/sqrt(Hz)
    assert c.gyro_noise_density == pytest.approx(math.radians(0.014))  # 0.014 deg/s/sqrt(Hz)
    # random walks: one sigma after 60 s equals the TCO for 1 K (0.2 mg/K, 0.015 deg/s/K)
    assert c.accel_bias_random_walk * math.sqrt(60.0) == pytest.approx(0.2e-3 * G)
    assert c.gyro_bias_random_walk * math.sqrt(60.0) == pytest.approx(math.radians(0.015))


def test_imu_noise_scale_multiplies_densities_and_walks_only():
    c = ImuConfig(rate_hz=100.0)
    s = c.scaled(3.0)
    assert s.accel_noise_density == 3.0 * c.accel_noise_density
    assert s.gyro_noise_density == 3.0 * c.gyro_noise_density
    assert s.accel_bias_random_walk == 3.0 * c.accel_bias_random_walk
    assert s.gyro_bias_random_walk == 3.0 * c.gyro_bias_random_walk
    assert (s.accel_bias_sigma, s.gyro_bias_sigma, s.rate_hz) == (
        c.accel_bias_sigma,
        c.gyro_bias_sigma,
        100.0,
    )
    with pytest.raises(SwarmInputError, match="imu_noise_scale"):
        c.scaled(-1.0)


def test_batched_imu_matches_the_single_imu_model_statistics():
    cfg = ImuConfig(rate_hz=200.0, accel_bias_random_walk=0.0, gyro_bias_random_walk=0.0)
    n = 2000
    imu = ImuArray(cfg, n, np.random.default_rng(0))
    R = np.broadcast_to(np.eye(3), (n, 3, 3))
    acc, gyr = imu.measure(np.zeros((n, 3)), R, np.full((n, 3), 0.1), np.random.default_rng(1))
    np.testing.assert_allclose(
        (acc - imu.accel_bias).std(axis=0), cfg.accel_noise_density * math.sqrt(200), rtol=0.06
    )
    sd_g = cfg.gyro_noise_density * math.sqrt(200)
    np.testing.assert_allclose((gyr - imu.gyro_bias).mean(axis=0), 0.1, atol=4 * sd_g / math.sqrt(n))
    np.testing.assert_allclose(np.mean(acc - imu.accel_bias, axis=0), [0, 0, G], atol=2e-3)
    assert imu.accel_bias.std() == pytest.approx(cfg.accel_bias_sigma, rel=0.06)
    # the same model as the per-drone ImuModel: same seeds, same draws, same numbers
    a1, g1 = ImuArray(cfg, 1, np.random.default_rng(2)).measure(
        np.array([[1.0, 2.0, 3.0]]), np.eye(3)[None], np.array([[0.1, 0.2, 0.3]]), np.random.default_rng(3)
    )
    ref = ImuModel(cfg, np.random.default_rng(2)).measure(
        np.array([1.0, 2.0, 3.0]), np.eye(3), np.array([0.1, 0.2, 0.3]), np.random.default_rng(3)
    )
    np.testing.assert_allclose(a1[0], ref.accel, atol=1e-12)
    np.testing.assert_allclose(g1[0], ref.gyro, atol=1e-12)


# ----- barometer and magnetometer -------------------------------------------------------------------------
def test_barometer_noise_and_bias_drift_follow_the_ms5611_model():
    cfg = BarometerConfig()
    assert cfg.noise_sigma_m == pytest.approx(1.2 / (1.225 * G), abs=2e-3)  # 0.012 mbar RMS at OSR 4096
    n = 2500
    rng = np.random.default_rng(0)
    baro = Barometer(cfg, n, rng)
    np.testing.assert_array_equal(baro.bias_m, 0.0)  # zeroed on the ground
    z = np.full(n, 5.0)
    first = baro.measure(z, rng)
    assert np.std(first - 5.0) == pytest.approx(cfg.noise_sigma_m, rel=0.05)
    # after 300 s (one time constant) the bias spread is sigma_b sqrt(1 - e^-2), whatever the step
    # (exact discretisation): 1 s steps and 0.2 s steps agree
    for _ in range(300):
        baro.measure(z, rng, dt_s=1.0)
    expected = cfg.bias_sigma_m * math.sqrt(1 - math.exp(-2.0))
    assert np.std(baro.bias_m) == pytest.approx(expected, rel=0.06)
    b2 = Barometer(cfg, n, np.random.default_rng(1))
    for _ in range(1500):
        b2.measure(z, rng, dt_s=0.2)
    assert np.std(b2.bias_m) == pytest.approx(expected, rel=0.06)
    with pytest.raises(SwarmInputError, match="barometer.noise_sigma_m"):
        BarometerConfig(noise_sigma_m=-1.0)


def test_magnetometer_heading_is_offset_plus_rm3100_noise_and_wraps():
    cfg = MagnetometerConfig()
    assert cfg.heading_sigma_rad == pytest.approx(15e-9 / 20e-6, rel=1e-6)
    n = 4000
    rng = np.random.default_rng(0)
    mag = Magnetometer(cfg, n, rng)
    assert np.std(mag.offset_rad) == pytest.approx(math.radians(0.5), rel=0.05)
    yaw = np.full(n, math.pi - 1e-4)  # readings wrap across +-pi
    h = mag.measure(yaw, rng)
    assert np.all((h >= -math.pi) & (h < math.pi))
    err = (h - yaw - mag.offset_rad + math.pi) % (2 * math.pi) - math.pi
    assert np.std(err) == pytest.approx(cfg.heading_sigma_rad, rel=0.05)
    h2 = mag.measure(yaw, rng)
    err2 = (h2 - yaw - mag.offset_rad + math.pi) % (2 * math.pi) - math.pi
    assert abs(np.mean(err2)) < 4 * cfg.heading_sigma_rad / math.sqrt(n)  # the offset is constant
    with pytest.raises(SwarmInputError, match="magnetometer.horizontal_field_t"):
        MagnetometerConfig(horizontal_field_t=0.0)


# ----- camera landmarks -----------------------------------------------------------------------------------
class _Building:
    def __init__(self, center, size, yaw=0.0):
        self.center_m, self.size_m, self.yaw_deg = center, size, yaw


def _BUILDINGS_FOR_IDS(boxes: Boxes):
    """Footprint corners the way ``swarm.scenario.Building.corners_m`` lists them, per box."""
    from swarm.scenario import Building

    for c, h, yaw in zip(boxes.center_m, boxes.half_size_m, boxes.yaw_rad, strict=True):
        b = Building(
            "b", (float(c[0]), float(c[1])), (2 * float(h[0]), 2 * float(h[1]), 1.0), math.degrees(yaw)
        )
        yield b.corners_m()


QUIET_CAM = CameraConfig(width=320, height=240, fov_y_rad=math.radians(60.0), mount_xyz_m=(0.0, 0.0, 0.0))


def _quiet(**kw) -> CameraLandmarkConfig:
    return CameraLandmarkConfig(
        camera=kw.pop("camera", QUIET_CAM), pixel_sigma_px=0.0, depth_sigma_at_1m_m=0.0, **kw
    )


def _level(n: int = 1) -> np.ndarray:
    return np.broadcast_to(np.eye(3), (n, 3, 3))


def test_landmark_straight_ahead_lands_on_the_image_centre_at_its_range():
    obs = observe_landmarks(
        _quiet(), np.array([[10.0, 0.0, 1.5]]), Boxes.from_buildings([]), np.array([[0.0, 0.0, 1.5]]),
        _level(), np.random.default_rng(0),
    )  # fmt: skip
    assert obs.valid[0, 0] and obs.ids[0, 0] == 0 and obs.valid.sum() == 1
    assert (obs.u_px[0, 0], obs.v_px[0, 0]) == pytest.approx((159.5, 119.5))  # Drake's principal point
    assert obs.range_m[0, 0] == pytest.approx(10.0)
    assert obs.azimuth_rad[0, 0] == pytest.approx(0.0, abs=1e-12)
    assert obs.elevation_rad[0, 0] == pytest.approx(0.0, abs=1e-12)


def test_field_of_view_edges_pitch_and_mount_by_hand():
    f = 0.5 * 240 / math.tan(math.radians(30.0))  # 207.85 px
    half_h = math.atan(159.5 / f)  # horizontal half-angle to the centre of the last pixel column
    inside = [10.0, 10.0 * math.tan(half_h - 1e-3), 0.0]  # just inside the left edge
    outside = [10.0, 10.0 * math.tan(half_h + 0.01), 0.0]  # just outside
    up = [10.0, 0.0, 10.0 * math.tan(math.radians(29.0))]  # 29 deg up: in the 60 deg vertical fov
    too_up = [10.0, 0.0, 10.0 * math.tan(math.radians(31.0))]
    behind = [-10.0, 0.0, 0.0]
    obs = observe_landmarks(
        _quiet(), np.array([inside, outside, up, too_up, behind]), Boxes.from_buildings([]),
        np.zeros((1, 3)), _level(), np.random.default_rng(0),
    )  # fmt: skip
    seen = set(obs.ids[obs.valid].tolist())
    assert seen == {0, 2}
    col = list(obs.ids[0]).index(0)
    assert obs.u_px[0, col] == pytest.approx(159.5 - f * math.tan(half_h - 1e-3), abs=1e-9)  # left = +y
    assert obs.u_px[0, col] < 1.0
    col = list(obs.ids[0]).index(2)
    assert obs.v_px[0, col] == pytest.approx(119.5 - f * math.tan(math.radians(29.0)), abs=1e-9)  # up = -v
    assert obs.elevation_rad[0, col] == pytest.approx(math.radians(29.0))
    # a camera pitched 20 deg down, mounted 0.1 m forward: a point 20 deg below its axis is on the centre
    cam = CameraConfig(mount_xyz_m=(0.1, 0.0, 0.0), mount_pitch_rad=math.radians(20.0))
    pt = [0.1 + 5.0 * math.cos(math.radians(20.0)), 0.0, 10.0 - 5.0 * math.sin(math.radians(20.0))]
    o2 = observe_landmarks(_quiet(camera=cam), np.array([pt]), Boxes.from_buildings([]),
                           np.array([[0.0, 0.0, 10.0]]), _level(), np.random.default_rng(0))  # fmt: skip
    assert (o2.u_px[0, 0], o2.v_px[0, 0]) == pytest.approx(cam.center_px, abs=1e-9)
    assert o2.range_m[0, 0] == pytest.approx(5.0)
    assert o2.elevation_rad[0, 0] == pytest.approx(-math.radians(20.0))
    # body-origin vector and the planar pair: 0.1 + 5 cos 20deg ahead, 5 sin 20deg below
    np.testing.assert_allclose(o2.body_vectors()[0, 0], [pt[0], 0.0, pt[2] - 10.0], atol=1e-9)
    r, b = o2.planar_range_bearing(np.zeros((1, 2)))
    assert r[0, 0] == pytest.approx(pt[0]) and b[0, 0] == pytest.approx(0.0, abs=1e-12)


def test_buildings_hide_what_is_behind_them_but_not_their_own_corners():
    boxes = Boxes.from_buildings([_Building((15.0, 0.0), (4.0, 4.0, 6.0))])
    corners = boxes.corners()
    assert corners.shape == (8, 3)
    np.testing.assert_allclose(corners[0], [17.0, 2.0, 0.0])
    np.testing.assert_allclose(corners[4], [17.0, 2.0, 6.0])
    lms = np.vstack([[[25.0, 0.0, 2.0], [25.0, 0.0, 14.0]], corners])  # behind (low), above the roof line
    obs = observe_landmarks(
        _quiet(), lms, boxes, np.array([[0.0, 0.0, 2.0]]), _level(), np.random.default_rng(0)
    )
    seen = set(obs.ids[obs.valid].tolist())
    assert 0 not in seen  # hidden
    assert 1 in seen  # seen over the roof
    # the near face's corners (x = 13) are visible, the far ground corners (x = 17) are hidden by the box
    near = {2 + 1, 2 + 2, 2 + 5, 2 + 6}
    far_ground = {2 + 0, 2 + 3}
    assert near <= seen and not (far_ground & seen)
    # a rotated box: the same slab test in its own frame
    rot = Boxes.from_buildings([_Building((10.0, 0.0), (2.0, 8.0, 5.0), yaw=90.0)])
    blocked = segments_blocked(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]),
                               np.array([[20.0, 0.0, 1.0], [20.0, 8.0, 1.0]]), rot)  # fmt: skip
    assert blocked.tolist() == [True, False]


def test_noise_levels_range_cut_and_k_nearest_packing():
    rng = np.random.default_rng(0)
    cfg = CameraLandmarkConfig(camera=QUIET_CAM, pixel_sigma_px=1.5, depth_sigma_at_1m_m=0.01, max_landmarks=3,
                               max_range_m=30.0)  # fmt: skip
    lms = np.array([[d, 0.0, 0.0] for d in (4.0, 8.0, 12.0, 16.0, 35.0)])
    n = 3000
    obs = observe_landmarks(cfg, lms, Boxes.from_buildings([]), np.zeros((n, 3)), _level(n), rng)
    assert obs.ids.shape == (n, 3)
    assert np.all(obs.ids == [0, 1, 2])  # the three nearest, nearest first; 16 m dropped by K, 35 m by range
    assert np.std(obs.u_px[:, 0]) == pytest.approx(1.5, rel=0.06)
    # range noise grows with depth squared: 0.16 m at 4 m, 1.44 m at 12 m
    assert np.std(obs.range_m[:, 0]) == pytest.approx(0.01 * 16, rel=0.08)
    assert np.std(obs.range_m[:, 2]) == pytest.approx(0.01 * 144, rel=0.08)
    np.testing.assert_allclose(cfg.range_sigma_m(np.array([4.0, 12.0])), [0.16, 1.44])
    assert cfg.bearing_sigma_rad == pytest.approx(1.5 / QUIET_CAM.focal_px)
    far = CameraLandmarkConfig(
        camera=QUIET_CAM, max_depth_m=10.0, pixel_sigma_px=0.0, depth_sigma_at_1m_m=0.0
    )
    o = observe_landmarks(far, lms, Boxes.from_buildings([]), np.zeros((1, 3)), _level(), rng)
    assert (
        np.isfinite(o.range_m[0, :2]).all() and np.isnan(o.range_m[0, 2:4]).all()
    )  # bearings only past 10 m


def test_batched_over_drones_equals_one_drone_at_a_time_and_rotations_are_respected():
    from swarm.agents.estimation.rotations import quat_to_rotation, rpy_to_quat

    rng = np.random.default_rng(3)
    boxes = Boxes.from_buildings([_Building((20.0, 5.0), (6.0, 4.0, 10.0), 30.0),
                                  _Building((-10.0, -15.0), (8.0, 8.0, 15.0))])  # fmt: skip
    lms = scene_landmarks(
        boxes, lamp_posts_xy=rng.uniform(-30, 30, (20, 2)), markers_xyz=rng.uniform(-30, 30, (5, 3))
    )
    assert lms.shape == (16 + 20 + 5, 3) and np.all(lms[16:36, 2] == 4.0)
    # planar ids: ground and roof corner of a box share the footprint corner (the env's 2-D landmark order)
    planar = planar_landmark_ids(np.arange(len(lms)), len(boxes))
    flat = np.array([c for b in _BUILDINGS_FOR_IDS(boxes) for c in b] + list(lms[16:, :2]))
    np.testing.assert_allclose(flat[planar], lms[:, :2], atol=1e-9)
    assert planar_landmark_ids(np.array([-1]), 2)[0] == -1
    n = 12
    pos = np.column_stack([rng.uniform(-25, 25, (n, 2)), rng.uniform(1, 12, n)])
    R = quat_to_rotation(rpy_to_quat(np.column_stack([rng.normal(0, 0.2, (n, 2)), rng.uniform(-3, 3, n)])))
    cfg = _quiet(max_landmarks=40, max_depth_m=100.0)
    all_obs = observe_landmarks(cfg, lms, boxes, pos, R, np.random.default_rng(0))
    assert all_obs.valid.sum() > n  # something is seen
    for i in range(n):
        one = observe_landmarks(cfg, lms, boxes, pos[i : i + 1], R[i : i + 1], np.random.default_rng(0))
        np.testing.assert_array_equal(one.ids[0], all_obs.ids[i])
        np.testing.assert_allclose(one.u_px[0], all_obs.u_px[i], equal_nan=True)
    # every valid detection: the noise-free body vector equals R^T (L - p)
    i, k = np.nonzero(all_obs.valid)
    want = np.einsum("nji,nj->ni", R[i], lms[all_obs.ids[i, k]] - pos[i])
    np.testing.assert_allclose(all_obs.body_vectors()[i, k], want, atol=1e-9)
    # levelled with the true roll/pitch, the planar pair is the world-horizontal range and the bearing from yaw
    r, b = all_obs.planar_range_bearing(np.column_stack([np.arctan2(R[:, 2, 1], R[:, 2, 2]),
                                                         np.arcsin(-R[:, 2, 0])]))  # fmt: skip
    d = lms[all_obs.ids[i, k]] - pos[i]
    yaw = np.arctan2(R[i, 1, 0], R[i, 0, 0])
    np.testing.assert_allclose(r[i, k], np.hypot(d[:, 0], d[:, 1]), atol=1e-9)
    np.testing.assert_allclose(np.cos(b[i, k] - (np.arctan2(d[:, 1], d[:, 0]) - yaw)), 1.0, atol=1e-12)


def test_a_thousand_drones_and_hundreds_of_landmarks_run_in_one_call():
    rng = np.random.default_rng(1)
    boxes = Boxes.from_buildings(
        [_Building(tuple(c), (10.0, 10.0, 20.0)) for c in np.stack(np.meshgrid([-60, -20, 20, 60], [-60, -20, 20, 60]), -1).reshape(-1, 2)]
    )  # fmt: skip
    lms = scene_landmarks(boxes, lamp_posts_xy=rng.uniform(-80, 80, (200, 2)))
    n = 1000
    pos = np.column_stack([rng.uniform(-80, 80, (n, 2)), np.full(n, 8.0)])
    keep = ~np.any(
        np.all(np.abs(pos[:, None, :2] - boxes.center_m[None]) < 6.0, axis=2), axis=1
    )  # not indoors
    pos = pos[keep]
    obs = observe_landmarks(CameraLandmarkConfig(), lms, boxes, pos, _level(len(pos)), rng)
    assert obs.ids.shape == (len(pos), 32)
    assert 2.0 < obs.valid.sum(axis=1).mean() < 32.0
    ids = obs.ids[obs.valid]
    assert ids.min() >= 0 and ids.max() < len(lms)


def test_bad_configuration_is_refused():
    with pytest.raises(SwarmInputError, match="camera_landmarks.max_range_m"):
        CameraLandmarkConfig(max_range_m=0.1, min_range_m=0.3)
    with pytest.raises(SwarmInputError, match="camera_landmarks.max_landmarks"):
        CameraLandmarkConfig(max_landmarks=0)


def test_occlusion_agrees_with_a_dense_point_sampling_reference():
    """The broad-phase + slab test against sampling 401 points along each segment (rotated boxes)."""
    rng = np.random.default_rng(0)
    bs = [
        _Building(tuple(rng.uniform(-30, 30, 2)), (*rng.uniform(2, 10, 2), float(rng.uniform(3, 20))),
                  float(rng.uniform(0, 90)))
        for _ in range(10)
    ]  # fmt: skip
    boxes = Boxes.from_buildings(bs)
    m = 600
    a = np.column_stack([rng.uniform(-40, 40, (m, 2)), rng.uniform(0, 25, m)])
    b = np.column_stack([rng.uniform(-40, 40, (m, 2)), rng.uniform(0, 25, m)])
    fast = segments_blocked(a, b, boxes, 0.05)
    ts = np.linspace(0.0, 1.0, 401)
    ref = np.zeros(m, dtype=bool)
    for bx in bs:
        c, s = math.cos(math.radians(bx.yaw_deg)), math.sin(math.radians(bx.yaw_deg))
        pts = a[:, None, :] + ts[None, :, None] * (b - a)[:, None, :]
        dx, dy = pts[..., 0] - bx.center_m[0], pts[..., 1] - bx.center_m[1]
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        ref |= (
            (np.abs(lx) < bx.size_m[0] / 2 - 0.05)
            & (np.abs(ly) < bx.size_m[1] / 2 - 0.05)
            & (pts[..., 2] > 0.05)
            & (pts[..., 2] < bx.size_m[2] - 0.05)
        ).any(axis=1)
    assert ref.sum() > 60  # the case is not trivial
    assert np.all(fast[ref])  # every sampled hit is found
    assert np.sum(fast & ~ref) <= 0.01 * m  # the rest are grazing hits between the samples
