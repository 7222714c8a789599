"""Vision: Canny stages against cv2.Canny, the wall distance on Drake-rendered frames."""

from __future__ import annotations

import numpy as np
import pytest
import skimage.data

from swarm.agents.vision import (
    canny_cv2,
    canny_stages,
    distance_from_row,
    edge_f1,
    gaussian_kernel,
    smooth,
    smooth_separable,
    wall_distance,
)
from swarm.errors import SwarmInputError
from swarm.world.camera import CameraConfig, WallScene, render_frame

PHOTOS = ["camera", "astronaut", "coins", "brick", "coffee"]
PARAMS = [(1.4, 50.0, 120.0), (2.0, 20.0, 60.0)]


@pytest.fixture(scope="module")
def rendered() -> dict[str, tuple[np.ndarray, np.ndarray, WallScene, CameraConfig]]:
    out = {}
    for name, scene, cam in [
        ("level_3m", WallScene(3.0, 1.0), CameraConfig()),
        ("pitched_1.5m", WallScene(1.5, 0.8), CameraConfig(width=256, height=192, mount_pitch_rad=0.2)),
    ]:
        rgb, depth = render_frame(scene, cam)
        out[name] = (rgb, depth, scene, cam)
    return out


@pytest.mark.parametrize("name", PHOTOS, ids=PHOTOS)
@pytest.mark.parametrize("sigma,low,high", PARAMS, ids=["s1.4", "s2.0"])
def test_canny_matches_cv2_on_photographs(name, sigma, low, high):
    img = getattr(skimage.data, name)()
    st = canny_stages(img, sigma, low, high)
    ref = canny_cv2(img, sigma, low, high)
    assert ref.sum() > 1000  # a real edge map, not an empty one
    assert edge_f1(st.edges, ref) >= 0.95


@pytest.mark.parametrize("name", ["level_3m", "pitched_1.5m"])
def test_canny_matches_cv2_on_rendered_frames(rendered, name):
    rgb = rendered[name][0]
    st = canny_stages(rgb, 1.4, 20, 50)
    ref = canny_cv2(rgb, 1.4, 20, 50)
    assert ref.sum() > 200
    assert edge_f1(st.edges, ref) >= 0.95


def test_canny_stages_are_consistent():
    img = skimage.data.camera()
    low, high = 30.0, 90.0
    st = canny_stages(img, 1.5, low, high)
    # eq. 6: M_T keeps M above T and zeroes the rest
    np.testing.assert_array_equal(st.thresholded, np.where(st.magnitude > low, st.magnitude, 0.0))
    # eq. 4-5
    np.testing.assert_allclose(st.magnitude, np.hypot(st.grad_u, st.grad_v))
    np.testing.assert_allclose(np.cos(st.direction) * st.magnitude, st.grad_u, atol=1e-9)
    # each stage is a subset of the one before it; strong edges always survive hysteresis
    assert not np.any(st.nms & (st.thresholded == 0))
    assert not np.any((st.strong | st.weak) & ~st.nms)
    assert not np.any(st.strong & st.weak)
    assert np.all(st.edges[st.strong])
    assert not np.any(st.edges & ~(st.strong | st.weak))
    assert 0 < st.edges.sum() < st.nms.sum()


def test_gaussian_kernel_uses_the_mended_formula():
    sigma = 1.3
    g = gaussian_kernel(sigma)
    r = g.shape[0] // 2
    assert g.shape == (2 * int(np.ceil(3 * sigma)) + 1,) * 2
    assert g.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(g, g.T)
    # exp(-(u^2+v^2) / (2 sigma^2)): the ratio of neighbours pins the exponent's denominator
    assert g[r, r] / g[r, r + 1] == pytest.approx(np.exp(1 / (2 * sigma**2)))
    assert g[r, r] / g[r + 1, r + 1] == pytest.approx(np.exp(2 / (2 * sigma**2)))
    # 1 / (2 pi sigma^2): the sampled kernel sums to ~1 before renormalisation
    u = np.arange(-r, r + 1)
    raw = np.exp(-(u[:, None] ** 2 + u[None, :] ** 2) / (2 * sigma**2)) / (2 * np.pi * sigma**2)
    assert raw.sum() == pytest.approx(1.0, abs=0.01)


def test_rendered_depth_matches_the_scene(rendered):
    _, depth, scene, cam = rendered["level_3m"]
    h, w = depth.shape
    assert depth[h // 4, w // 2] == pytest.approx(scene.wall_distance_m, abs=0.01)


CASES = [
    (1.0, 0.5, 0.25),
    (1.0, 0.5, 0.0),
    (2.0, 0.8, 0.0),
    (3.0, 1.0, 0.15),
    (4.0, 1.2, 0.1),
    (5.0, 1.0, 0.0),
]


@pytest.mark.parametrize("d,h,pitch", CASES, ids=[f"d{d}_h{h}_p{p}" for d, h, p in CASES])
def test_wall_distance_on_rendered_frames(d, h, pitch):
    cam = CameraConfig(mount_pitch_rad=pitch)
    rgb, _ = render_frame(WallScene(d, h), cam)
    edges = canny_cv2(rgb, 1.4, 20, 50)
    est = wall_distance(
        edges, camera_height_m=h, focal_px=cam.focal_px, c_y=cam.center_px[1], pitch_rad=pitch
    )
    assert est is not None and abs(est - d) / d < 0.10, est


def test_wall_distance_none_when_boundary_out_of_view():
    cam = CameraConfig(mount_pitch_rad=0.0)  # 30 deg half FOV: a 1 m wall at 1 m height hides the floor line
    rgb, _ = render_frame(WallScene(1.0, 1.0), cam)
    est = wall_distance(
        canny_cv2(rgb, 1.4, 20, 50), camera_height_m=1.0, focal_px=cam.focal_px, c_y=cam.center_px[1]
    )
    assert est is None


def test_distance_from_row_level_and_pitched():
    f, cy, h = 200.0, 119.5, 1.2
    assert distance_from_row(cy + 40.0, camera_height_m=h, focal_px=f, c_y=cy) == pytest.approx(h * f / 40.0)
    assert distance_from_row(cy - 5.0, camera_height_m=h, focal_px=f, c_y=cy) is None  # above the horizon
    p = 0.2
    d = distance_from_row(cy, camera_height_m=h, focal_px=f, c_y=cy, pitch_rad=p)
    assert d == pytest.approx(h / np.tan(p))


@pytest.mark.parametrize("name", ["camera", "astronaut"])
@pytest.mark.parametrize("sigma", [1.4, 2.0])
def test_separable_smoothing_equals_the_eq3_convolution(name, sigma):
    """The fast path's two 1-D passes give the 2-D convolution of eq. 2-3 (borders included) to rounding."""
    img = getattr(skimage.data, name)()
    ref = smooth(img, sigma)
    fast = smooth_separable(img, sigma)
    assert np.max(np.abs(fast - ref)) < 1e-9
    assert np.array_equal(np.rint(fast), np.rint(ref))  # the same 8-bit image goes into the gradient


def test_bad_inputs_raise_swarm_input_error():
    img = skimage.data.camera()
    with pytest.raises(SwarmInputError, match="sigma"):
        canny_stages(img, 0.0, 10, 20)
    with pytest.raises(SwarmInputError, match="low/high"):
        canny_stages(img, 1.0, 30, 20)
    with pytest.raises(SwarmInputError, match="camera.fov_y_rad"):
        CameraConfig(fov_y_rad=4.0)


def test_camera_on_a_drone_body_sees_what_the_world_fixed_camera_sees():
    """add_camera on a floating body (as the world builder mounts it on each drone) renders the same frame."""
    from pydrake.geometry import Box
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.multibody.tree import SpatialInertia
    from pydrake.systems.framework import DiagramBuilder

    from swarm.world.camera import add_camera

    scene, cam = (
        WallScene(2.5, 1.0, panels=()),
        CameraConfig(mount_xyz_m=(0.1, 0.0, -0.05), mount_pitch_rad=0.1),
    )
    ref, _ = render_frame(scene, cam)
    builder = DiagramBuilder()
    plant, sg = AddMultibodyPlantSceneGraph(builder, 0.0)
    body = plant.AddRigidBody("drone", SpatialInertia.SolidBoxWithMass(1.0, 0.3, 0.3, 0.1))
    world = plant.world_body()
    plant.RegisterVisualGeometry(
        world, RigidTransform([0, 0, -0.05]), Box(200, 200, 0.1), "g", np.array(scene.ground_rgba)
    )
    plant.RegisterVisualGeometry(
        world, RigidTransform([2.6, 0, 4.0]), Box(0.2, 60, 8), "w", np.array(scene.wall_rgba)
    )
    plant.Finalize()
    sensor = add_camera(builder, sg, plant.GetBodyFrameIdOrThrow(body.index()), cam)
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    plant.SetFreeBodyPose(plant.GetMyContextFromRoot(ctx), body, RigidTransform([-0.1, 0.0, 1.05]))
    img = np.array(sensor.color_image_output_port().Eval(sensor.GetMyContextFromRoot(ctx)).data)[:, :, :3]
    assert np.mean(np.all(img == ref, axis=2)) > 0.995
