"""The drone's forward camera: its mount description and a minimal Drake scene that renders a frame.

:class:`CameraConfig` describes the camera (resolution, vertical field of view, rate and the mount on the drone
body); :meth:`CameraConfig.color_camera` gives the Drake ``ColorRenderCamera`` and :meth:`CameraConfig.X_BC` the
pose of the optical frame in the body frame, so the world builder can attach one ``RgbdSensor`` per drone.

:func:`make_camera_scene` builds a tiny diagram (``MultibodyPlant`` + ``SceneGraph`` with ``RenderEngineVtk``,
a ground plane and a coloured wall box in front of a world-fixed ``RgbdSensor``); :func:`render_frame` renders
it headless. Tests and figures use it to produce frames at a known wall distance and camera height.

Drake's camera optical frame ``C`` has +x right, +y down, +z forward (out of the lens). The body frame ``B`` of
the mount is the drone's FLU frame (+x forward, +y left, +z up).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.errors import SwarmInputError

RENDERER_NAME = "swarm_vtk"

#: The mount of every drone's forward camera (FLU body frame): 10 cm ahead of and 3 cm below the centre of
#: mass, tilted 10 deg down; the front arm, rotor and leg lie within 0.3 m of the lens and are clipped.
DRONE_CAMERA_MOUNT_XYZ_M = (0.1, 0.0, -0.03)
DRONE_CAMERA_PITCH_RAD = float(np.deg2rad(10.0))
DRONE_CAMERA_NEAR_M = 0.3


@dataclass(frozen=True)
class CameraConfig:
    """A forward-looking camera on the drone.

    Attributes:
        width: Image width (pixels).
        height: Image height (pixels).
        fov_y_rad: Vertical field of view.
        rate_hz: Frame rate.
        mount_xyz_m: Position of the camera in the drone body frame (FLU).
        mount_pitch_rad: Downward tilt of the optical axis (positive looks down).
        near_m: Near clipping plane.
        far_m: Far clipping plane.
    """

    width: int = 320
    height: int = 240
    fov_y_rad: float = float(np.deg2rad(60.0))
    rate_hz: float = 10.0
    mount_xyz_m: tuple[float, float, float] = (0.1, 0.0, 0.0)
    mount_pitch_rad: float = 0.0
    near_m: float = 0.05
    far_m: float = 100.0

    def __post_init__(self) -> None:
        if self.width < 8 or self.height < 8:
            raise SwarmInputError(
                "camera.width/height", f"must be >= 8 pixels, got {self.width}x{self.height}"
            )
        if not 0.0 < self.fov_y_rad < np.pi:
            raise SwarmInputError("camera.fov_y_rad", f"must be in (0, pi), got {self.fov_y_rad}")
        if not self.rate_hz > 0:
            raise SwarmInputError("camera.rate_hz", f"must be positive, got {self.rate_hz}")
        if not 0 < self.near_m < self.far_m:
            raise SwarmInputError("camera.near_m", "need 0 < near_m < far_m")
        if abs(self.mount_pitch_rad) >= 0.5 * np.pi:
            raise SwarmInputError("camera.mount_pitch_rad", "must be within (-pi/2, pi/2)")

    @property
    def focal_px(self) -> float:
        """Focal length in pixels (square pixels)."""
        return 0.5 * self.height / np.tan(0.5 * self.fov_y_rad)

    @property
    def center_px(self) -> tuple[float, float]:
        """Principal point ``(c_x, c_y)`` in pixels (Drake's convention: ``size / 2 - 0.5``)."""
        return 0.5 * self.width - 0.5, 0.5 * self.height - 0.5

    def nearest_ground_in_view_m(self, body_height_m: float) -> float:
        """Horizontal distance from the body origin to the nearest ground seen (bottom image row), body level."""
        h = body_height_m + self.mount_xyz_m[2]
        depression = self.mount_pitch_rad + np.arctan2(self.height - 1 - self.center_px[1], self.focal_px)
        return float(h / np.tan(depression) + self.mount_xyz_m[0])

    def R_BC(self) -> np.ndarray:
        """Rotation of the optical frame in the body frame (forward-looking, tilted down by the pitch)."""
        t = self.mount_pitch_rad
        cz = np.array([np.cos(t), 0.0, -np.sin(t)])  # optical axis
        cy = np.array([-np.sin(t), 0.0, -np.cos(t)])  # image down
        cx = np.cross(cy, cz)  # image right
        return np.column_stack([cx, cy, cz])

    def X_BC(self):
        """Pose of the optical frame in the body frame as a Drake ``RigidTransform``."""
        from pydrake.math import RigidTransform, RotationMatrix

        return RigidTransform(RotationMatrix(self.R_BC()), np.array(self.mount_xyz_m, dtype=float))

    def color_camera(self, renderer_name: str = RENDERER_NAME):
        """The Drake ``ColorRenderCamera`` of this camera (sensor frame = optical frame)."""
        from pydrake.geometry import ClippingRange, ColorRenderCamera, RenderCameraCore
        from pydrake.math import RigidTransform
        from pydrake.systems.sensors import CameraInfo

        core = RenderCameraCore(
            renderer_name,
            CameraInfo(self.width, self.height, self.fov_y_rad),
            ClippingRange(self.near_m, self.far_m),
            RigidTransform(),
        )
        return ColorRenderCamera(core, False)

    def depth_camera(self, renderer_name: str = RENDERER_NAME):
        """The Drake ``DepthRenderCamera`` matching :meth:`color_camera`."""
        from pydrake.geometry import ClippingRange, DepthRange, DepthRenderCamera, RenderCameraCore
        from pydrake.math import RigidTransform
        from pydrake.systems.sensors import CameraInfo

        core = RenderCameraCore(
            renderer_name,
            CameraInfo(self.width, self.height, self.fov_y_rad),
            ClippingRange(self.near_m, self.far_m),
            RigidTransform(),
        )
        return DepthRenderCamera(core, DepthRange(self.near_m * 1.01, min(self.far_m * 0.99, 65.0)))


def drone_camera(width: int, height: int, fov_y_rad: float, rate_hz: float = 10.0) -> CameraConfig:
    """The forward camera every drone carries (the mount of :data:`DRONE_CAMERA_MOUNT_XYZ_M`)."""
    return CameraConfig(width=width, height=height, fov_y_rad=fov_y_rad, rate_hz=rate_hz,
                        mount_xyz_m=DRONE_CAMERA_MOUNT_XYZ_M, mount_pitch_rad=DRONE_CAMERA_PITCH_RAD,
                        near_m=DRONE_CAMERA_NEAR_M)  # fmt: skip


@dataclass(frozen=True)
class WallScene:
    """A wall in front of a camera over a ground plane.

    Attributes:
        wall_distance_m: Horizontal distance from the camera to the wall face.
        camera_height_m: Height of the camera above the ground.
        wall_rgba: Wall colour.
        ground_rgba: Ground colour.
        wall_height_m: Wall height.
        wall_width_m: Wall width (across the view).
    """

    wall_distance_m: float = 3.0
    camera_height_m: float = 1.0
    wall_rgba: tuple[float, float, float, float] = (0.95, 0.88, 0.75, 1.0)
    ground_rgba: tuple[float, float, float, float] = (0.22, 0.32, 0.22, 1.0)
    wall_height_m: float = 8.0
    wall_width_m: float = 60.0
    #: Panels on the wall face: ``(y_centre_m, z_bottom_m, width_m, height_m, rgba)`` (doors, windows).
    panels: tuple[tuple[float, float, float, float, tuple[float, float, float, float]], ...] = (
        (-0.9, 0.0, 0.9, 2.0, (0.35, 0.22, 0.12, 1.0)),
        (1.2, 1.2, 1.0, 0.9, (0.55, 0.75, 0.9, 1.0)),
        (3.2, 1.2, 1.0, 0.9, (0.55, 0.75, 0.9, 1.0)),
    )

    def __post_init__(self) -> None:
        if not self.wall_distance_m > 0:
            raise SwarmInputError("scene.wall_distance_m", f"must be positive, got {self.wall_distance_m}")
        if not self.camera_height_m > 0:
            raise SwarmInputError("scene.camera_height_m", f"must be positive, got {self.camera_height_m}")


def make_render_engine():
    """The VTK render engine the cameras use: a sky clear colour, a sun from above and a camera headlight."""
    from pydrake.geometry import LightParameter, MakeRenderEngineVtk, RenderEngineVtkParams

    params = RenderEngineVtkParams()
    params.default_clear_color = np.array([0.75, 0.85, 0.95])
    # A sun from above and behind the camera so the ground (seen at a grazing angle) is lit too.
    params.lights = [
        LightParameter(
            type="directional", direction=np.array([0.6, 0.3, -1.0]), frame="world", intensity=0.9
        ),
        LightParameter(
            type="directional", direction=np.array([1.0, 0.0, 0.0]), frame="camera", intensity=0.4
        ),
    ]
    return MakeRenderEngineVtk(params)


def ensure_renderer(scene_graph) -> str:
    """Add the cameras' renderer to ``scene_graph`` (before the diagram is built) unless present."""
    if not scene_graph.HasRenderer(RENDERER_NAME):
        scene_graph.AddRenderer(RENDERER_NAME, make_render_engine())
    return RENDERER_NAME


def add_camera(builder, scene_graph, parent_frame_id, camera: CameraConfig, X_PB=None, name: str = "camera"):
    """Add an ``RgbdSensor`` for ``camera`` on a SceneGraph frame (e.g. a drone body's frame id).

    Args:
        builder: The ``DiagramBuilder``.
        scene_graph: Its ``SceneGraph`` (the renderer is added if missing).
        parent_frame_id: ``FrameId`` of the body the camera is mounted on.
        camera: The camera description; the optical frame sits at ``camera.X_BC()`` in the body frame.
        X_PB: Pose of the mount's body frame in the parent frame (default identity).
        name: System name.

    Returns:
        The ``RgbdSensor`` (its query input is connected; the image ports are left to the caller).
    """
    from pydrake.math import RigidTransform
    from pydrake.systems.sensors import RgbdSensor

    ensure_renderer(scene_graph)
    X_PB = RigidTransform() if X_PB is None else X_PB
    sensor = builder.AddSystem(
        RgbdSensor(
            parent_frame_id, X_PB.multiply(camera.X_BC()), camera.color_camera(), camera.depth_camera()
        )
    )
    sensor.set_name(name)
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    return sensor


def make_camera_scene(scene: WallScene, camera: CameraConfig):
    """Build ``(diagram, sensor)``: a world-fixed ``RgbdSensor`` at ``camera_height_m`` looking at the wall.

    The camera's body frame sits at the world origin lifted to the camera height, facing +x; the wall face is
    the plane ``x = wall_distance_m``; the ground is the plane ``z = 0``.
    """
    from pydrake.geometry import Box as DrakeBox
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    ensure_renderer(scene_graph)
    world = plant.world_body()
    d, thick = scene.wall_distance_m, 0.2
    ground_len = 200.0
    plant.RegisterVisualGeometry(
        world,
        RigidTransform([0.0, 0.0, -0.05]),
        DrakeBox(ground_len, ground_len, 0.1),
        "ground",
        np.array(scene.ground_rgba),
    )
    plant.RegisterVisualGeometry(
        world,
        RigidTransform([d + 0.5 * thick, 0.0, 0.5 * scene.wall_height_m]),
        DrakeBox(thick, scene.wall_width_m, scene.wall_height_m),
        "wall",
        np.array(scene.wall_rgba),
    )
    for k, (yc, zb, w, h, rgba) in enumerate(scene.panels):
        plant.RegisterVisualGeometry(
            world,
            RigidTransform([d - 0.01, yc, zb + 0.5 * h]),
            DrakeBox(0.02, w, h),
            f"panel_{k}",
            np.array(rgba),
        )
    plant.Finalize()
    mx, my, mz = camera.mount_xyz_m
    X_WB = RigidTransform([-mx, -my, scene.camera_height_m - mz])  # puts the optical centre at (0, 0, h)
    sensor = add_camera(builder, scene_graph, scene_graph.world_frame_id(), camera, X_WB)
    builder.ExportOutput(sensor.color_image_output_port(), "color_image")
    builder.ExportOutput(sensor.depth_image_32F_output_port(), "depth_image")
    return builder.Build(), sensor


def render_frame(scene: WallScene, camera: CameraConfig) -> tuple[np.ndarray, np.ndarray]:
    """Render ``(rgb uint8 (H, W, 3), depth float32 (H, W) in m)`` of :func:`make_camera_scene`."""
    diagram, _ = make_camera_scene(scene, camera)
    context = diagram.CreateDefaultContext()
    color = diagram.GetOutputPort("color_image").Eval(context)
    depth = diagram.GetOutputPort("depth_image").Eval(context)
    rgb = np.array(color.data, copy=True)[:, :, :3]
    return rgb, np.array(depth.data, copy=True)[:, :, 0]


class FleetCameraScene:
    """A render-only Drake scene of a world: the ground, the buildings and every drone, one camera per drone.

    The physics diagram stays free of visual geometry and render engines (a ``SceneGraph`` with a render engine
    re-poses every perception geometry in it on each pose update, i.e. every physics step, whether or not a
    frame is rendered: it made each controller period 3.5 times dearer). Here the drones are bodies with no
    dynamics; :meth:`render` poses them from the physics' states and renders one drone's camera, so the cost is
    paid per rendered frame only.

    Args:
        airframes: One per drone (drawn from their SDF visual geometry).
        buildings: Boxes with ``center_m`` (x, y, z), ``size_m``, ``yaw_rad``, ``name`` and ``color`` (the world
            builder's :class:`swarm.world.plant.BoxObstacle`).
        camera: The camera every drone carries.
        ground_rgba: Colour of the ground plane (as the physics world's).
    """

    def __init__(self, airframes, buildings, camera: CameraConfig, ground_rgba=(0.55, 0.6, 0.5, 1.0)) -> None:
        from pydrake.geometry import Box as DrakeBox
        from pydrake.math import RigidTransform, RollPitchYaw
        from pydrake.multibody.parsing import Parser
        from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
        from pydrake.systems.framework import DiagramBuilder

        from swarm.world.sdf import airframe_to_sdf

        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        ensure_renderer(scene_graph)
        world = plant.world_body()
        plant.RegisterVisualGeometry(
            world, RigidTransform([0, 0, -0.05]), DrakeBox(200, 200, 0.1), "ground", np.array(ground_rgba)
        )
        for k, b in enumerate(buildings):
            x_wb = RigidTransform(RollPitchYaw(0, 0, b.yaw_rad), np.asarray(b.center_m, float))
            plant.RegisterVisualGeometry(world, x_wb, DrakeBox(*b.size_m), b.name or f"building_{k}",
                                         np.array([*b.color, 1.0]))  # fmt: skip
        parser = Parser(plant)
        sdf: dict[int, str] = {}
        self.bodies = []
        for i, af in enumerate(airframes):
            if id(af) not in sdf:
                sdf[id(af)] = airframe_to_sdf(af, model_name="__drone__", collision=False, visual=True)
            (instance,) = parser.AddModelsFromString(sdf[id(af)].replace("__drone__", f"drone_{i}", 1), "sdf")
            self.bodies.append(plant.GetBodyByName("body", instance))
        plant.Finalize()
        self.ports = []
        for i, body in enumerate(self.bodies):
            sensor = add_camera(builder, scene_graph, plant.GetBodyFrameIdOrThrow(body.index()), camera,
                                name=f"camera_{i}")  # fmt: skip
            self.ports.append(builder.ExportOutput(sensor.color_image_output_port(), f"drone_{i}.camera_rgb"))
        self.plant, self.camera = plant, camera
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self._plant_ctx = plant.GetMyMutableContextFromRoot(self.context)

    def render(self, i: int, states: np.ndarray) -> np.ndarray:
        """Drone ``i``'s frame (H, W, 3) uint8 with every drone posed from ``states`` (N, 12: position, ZYX
        roll-pitch-yaw, ...)."""
        from pydrake.math import RigidTransform, RollPitchYaw

        for body, s in zip(self.bodies, np.asarray(states, dtype=float)):
            self.plant.SetFreeBodyPose(self._plant_ctx, body, RigidTransform(RollPitchYaw(s[3:6]), s[0:3]))
        rgba = self.diagram.GetOutputPort(f"drone_{i}.camera_rgb").Eval(self.context).data
        return np.ascontiguousarray(rgba[:, :, :3])
