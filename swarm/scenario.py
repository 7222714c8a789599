"""Scenarios: a TOML file read into frozen dataclasses that *are* its schema.

Every table and key of a scenario file is a dataclass and field below, with the same name, so the dataclasses
document the format (and ``Scenario.to_dict()`` writes it back). A bad file stops with one line naming the
field and the fix (:class:`swarm.errors.SwarmInputError`); numbers outside the ranges stated below (finite but
physically absurd values that would hang, overflow or exhaust memory) are refused the same way, e.g.::

    drones[1].start_m: the drone starts inside building 'block_b'; move it outside the footprint

The embedded default (``swarm/scenarios/default.toml``: 3 drones, 2 stations, a small city block) is
``Scenario.default()``. Positions are metres in the world frame (x east, y north, z up; the ground is z = 0).

Example::

    from swarm.scenario import Scenario
    sc = Scenario.from_file("my_city.toml")
    sc2 = sc.with_overrides({"wind.gust_std_m_s": 1.5, "num_drones": 5})
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from swarm.errors import SwarmInputError

# ------------------------------------------------------------------------------------------------------
# the schema
# ------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class World:
    """The flying area.

    Attributes:
        size_m: Extent (x, y) of the area, from the origin; drones leaving it are out of bounds. Each in
            (0, 10 000] m.
        ceiling_m: Highest allowed altitude, (0, 500] m.
        cruise_altitude_m: Cruise height of scripted missions (paper section 2: 5-7 ft = 1.52-2.13 m), between
            0 and the ceiling.
        layer_spacing_m: Altitude separation between drones' cruise layers, >= 0, with the three layers
            ``cruise_altitude_m +- layer_spacing_m`` above 0.3 m and below the ceiling.
    """

    size_m: tuple[float, float] = (80.0, 80.0)
    ceiling_m: float = 30.0
    cruise_altitude_m: float = 1.8
    layer_spacing_m: float = 0.3


@dataclass(frozen=True)
class Rates:
    """Rates of the parts that run on a clock.

    Attributes:
        control_hz: Controller rate (Drake integrates the plant continuously between updates), [10, 2000] Hz.
        env_step_s: Simulated seconds one ``env.step`` advances: a whole number of controller periods, at
            most 10 s.
        imu_hz: IMU sample rate, (0, 2000] Hz.
        camera_hz: Camera frame rate (when the camera is enabled), (0, 120] Hz.
        slam_hz: SLAM update rate (odometry + landmark detections), (0, 2000] Hz.
    """

    control_hz: float = 100.0
    env_step_s: float = 0.1
    imu_hz: float = 100.0
    camera_hz: float = 5.0
    slam_hz: float = 10.0


@dataclass(frozen=True)
class Wind:
    """A steady wind plus gusts from a seeded first-order Gauss-Markov process per axis.

    Attributes:
        mean_m_s: Steady wind velocity (world frame), each component in [-30, 30] m/s.
        gust_std_m_s: Standard deviation of the gust velocity (per horizontal axis; half of it vertically),
            [0, 15] m/s.
        gust_time_constant_s: Correlation time of the gusts, (0, 3600] s.
    """

    mean_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    gust_time_constant_s: float = 2.0


@dataclass(frozen=True)
class Camera:
    """The forward camera on every drone.

    Attributes:
        enabled: Render frames (costly; off for fast RL runs).
        width_px: Image width, [8, 4096] px.
        height_px: Image height, [8, 4096] px.
        fov_y_deg: Vertical field of view, [1, 170] deg.
        in_observations: Put every drone's frame (at ``rates.camera_hz``) in its observation; false renders a
            drone's frames only while an onboard behaviour needs them (the facade approach of wall-mounted
            requests), which is far cheaper.
    """

    enabled: bool = False
    width_px: int = 160
    height_px: int = 120
    fov_y_deg: float = 60.0
    in_observations: bool = True


@dataclass(frozen=True)
class Sensors:
    """Noise of the sensors the drones carry.

    Attributes:
        detector_range_m: Landmark detector range, (0, 1000] m.
        detector_fov_deg: Landmark detector horizontal field of view, (0, 360] deg.
        range_sigma_m: Range noise, (0, 100] m.
        bearing_sigma_deg: Bearing noise, (0, 180] deg.
        miss_probability: Chance a visible landmark is not detected, [0, 1).
        clutter_rate: Mean false detections per scan, [0, 1000].
        odometry_sigma: Odometry noise [vx m/s, vy m/s, yaw rate rad/s], each in [0, 10].
        communication_radius_m: Drones see each other within this distance, (0, 100 000] m.
        imu_noise_scale: One multiplier on every IMU noise density and bias random walk, [0, 1000] (1.0: the
            Bosch BMI088 figures of :class:`swarm.world.sensors.ImuConfig`).
        landmarks: Camera landmark measurements on (the INS and the SLAM use them) or off (the drones fly on
            IMU, barometer and magnetometer alone and their horizontal position drifts).
    """

    detector_range_m: float = 25.0
    detector_fov_deg: float = 360.0
    range_sigma_m: float = 0.1
    bearing_sigma_deg: float = 1.0
    miss_probability: float = 0.05
    clutter_rate: float = 0.1
    odometry_sigma: tuple[float, float, float] = (0.05, 0.05, 0.01)
    communication_radius_m: float = 30.0
    imu_noise_scale: float = 1.0
    landmarks: bool = True


@dataclass(frozen=True)
class Building:
    """A static box (building or wall) standing on the ground.

    Attributes:
        name: Identifier.
        center_m: Footprint centre (x, y), inside the world.
        size_m: Extent (x, y, height) before the yaw rotation: x, y in (0, 20 000] m, height in (0, 1000] m.
        yaw_deg: Rotation of the footprint about z, [-360, 360] deg.
        color: RGB in 0..1 (distinct colours give the camera edges).
    """

    name: str
    center_m: tuple[float, float]
    size_m: tuple[float, float, float]
    yaw_deg: float = 0.0
    color: tuple[float, float, float] = (0.6, 0.6, 0.65)

    def contains(self, x: float, y: float, z: float = 0.0, margin_m: float = 0.0) -> bool:
        """Whether a point is inside the box grown by ``margin_m``."""
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        dx, dy = x - self.center_m[0], y - self.center_m[1]
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        return (
            abs(lx) <= self.size_m[0] / 2 + margin_m
            and abs(ly) <= self.size_m[1] / 2 + margin_m
            and z <= self.size_m[2] + margin_m
        )

    def corners_m(self) -> list[tuple[float, float]]:
        """The four footprint corners (x, y)."""
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        hx, hy = self.size_m[0] / 2, self.size_m[1] / 2
        out = []
        for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
            out.append(
                (self.center_m[0] + c * sx * hx - s * sy * hy, self.center_m[1] + s * sx * hx + c * sy * hy)
            )
        return out

    def nearest_face(self, x: float, y: float) -> tuple[float, float, tuple[float, float]]:
        """``(distance_m, end_clearance_m, outward_normal)`` of the vertical face nearest to ``(x, y)``.

        ``distance_m`` is signed (positive outside the footprint); ``end_clearance_m`` is how far the point's
        projection on that face lies from the nearer end of the face (negative: beyond it).
        """
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        dx, dy = x - self.center_m[0], y - self.center_m[1]
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        hx, hy = self.size_m[0] / 2, self.size_m[1] / 2
        faces = [  # (signed distance, end clearance, local normal)
            (lx - hx, hy - abs(ly), (1.0, 0.0)),
            (-lx - hx, hy - abs(ly), (-1.0, 0.0)),
            (ly - hy, hx - abs(lx), (0.0, 1.0)),
            (-ly - hy, hx - abs(lx), (0.0, -1.0)),
        ]
        d, end, (nx, ny) = min(faces, key=lambda f: abs(f[0]) if f[1] >= 0 else abs(f[0]) + 1e6)
        return d, end, (c * nx - s * ny, s * nx + c * ny)


@dataclass(frozen=True)
class Station:
    """A ground vehicle: a charger and supply truck (the PDP's stations V).

    Attributes:
        name: Identifier.
        position_m: Landing pad (x, y, z): inside the world, outside buildings, 0 <= z < the ceiling.
        charge_power_w: Charging power into a landed drone's battery, [0, 100 000] W.
        supplies: Items a drone can load here (empty: every item).
    """

    name: str
    position_m: tuple[float, float, float]
    charge_power_w: float = 400.0
    supplies: tuple[str, ...] = ()


@dataclass(frozen=True)
class Item:
    """A kind of item.

    Attributes:
        weight_kg: Mass of one item, (0, 1000] kg.
    """

    weight_kg: float


@dataclass(frozen=True)
class Drone:
    """A delivery drone.

    Attributes:
        name: Identifier (the env names agents ``drone_i`` in this order).
        airframe: Airframe preset name or path to an airframe TOML file (the file is read and checked).
        start_m: Start position (x, y, z); z is the height of the body origin: inside the world, outside
            buildings, 0 <= z < the ceiling, and no closer to another drone than half their two rotor spans.
        yaw_deg: Start heading, [-360, 360] deg.
        charge: Initial state of charge (0..1].
        load: Items aboard at the start: counts in [0, 1 000 000], their mass within the payload capacity.
        capacity_kg: Payload capacity (0: the airframe's ``max_payload_kg``), at most ``max_payload_kg``.
        max_range_m: Range on a full battery at cruise (0: derived from the battery at cruise speed),
            [0, 1 000 000] m.
        rotor_failure_s: Time at which rotor 1 fails (negative: never; else at most 86 400 s); a scenario
            option for fault tests.
    """

    name: str = ""
    airframe: str = "seed"
    start_m: tuple[float, float, float] = (0.0, 0.0, 0.1)
    yaw_deg: float = 0.0
    charge: float = 1.0
    load: dict[str, int] = field(default_factory=dict)
    capacity_kg: float = 0.0
    max_range_m: float = 0.0
    rotor_failure_s: float = -1.0


@dataclass(frozen=True)
class Request:
    """A delivery (positive item counts) or pickup (negative) at a site.

    Attributes:
        name: Identifier.
        position_m: Site (x, y), inside the world and outside buildings.
        items: Item counts: positive delivered there, negative picked up there; nonzero, |count| <= 1 000 000.
        arrival_s: When the request appears on the board (0: at the start), [0, 86 400] s.
        wall_standoff_m: 0: a site in the street (served by hovering low over it). Above 0: a wall-mounted
            delivery point (a parcel box on a facade): ``position_m`` lies on a building face (within 0.3 m
            outside it, at least 1 m from its ends); the drone closes on the wall with its camera's Canny wall
            distance (:mod:`swarm.agents.facade_approach`) and releases when it holds this distance between
            its body centre and the wall, [0.5, 3] m, at least the rotors' half span + 0.2 m and far enough for
            the camera to see the wall's foot. Needs ``[camera] enabled = true``.
        wall_height_m: Height of a wall-mounted point (the drone hovers there), [0.3, 2.5] m.
    """

    name: str
    position_m: tuple[float, float]
    items: dict[str, int] = field(default_factory=dict)
    arrival_s: float = 0.0
    wall_standoff_m: float = 0.0
    wall_height_m: float = 0.8

    @property
    def wall_mounted(self) -> bool:
        return self.wall_standoff_m > 0.0


@dataclass(frozen=True)
class Landmark:
    """An extra point landmark (building corners are landmarks already).

    Attributes:
        position_m: (x, y).
    """

    position_m: tuple[float, float]


@dataclass(frozen=True)
class MovingObstacle:
    """A moving obstacle (ODESA: dynamic): a sphere flying back and forth between two points.

    Attributes:
        start_m: One end (x, y, z).
        end_m: Other end (x, y, z).
        speed_m_s: Speed along the segment, (0, 100] m/s.
        radius_m: Collision radius, (0, 100] m.
    """

    start_m: tuple[float, float, float]
    end_m: tuple[float, float, float]
    speed_m_s: float = 2.0
    radius_m: float = 0.5


@dataclass(frozen=True)
class Scenario:
    """A whole scenario (the TOML file's top level).

    Attributes:
        name: Identifier.
        description: Free text.
        seed: Default seed (``reset(seed=...)`` overrides it), an integer in [0, 2**63 - 1].
        max_duration_s: Episode time limit (truncation), (0, 86 400] s.
        world: The area.
        rates: Clocks.
        wind: Wind.
        camera: Camera.
        sensors: Sensor noise.
        items: Item kinds by name.
        buildings: Static boxes.
        stations: Chargers / supply trucks.
        drones: The fleet (1 to 100 000 drones; see :mod:`swarm.sizing` for what fits this machine).
        requests: Requests (some may arrive later).
        landmarks: Extra landmarks.
        moving_obstacles: Moving obstacles.
        solar_irradiance_w_m2: Sunlight for drones with a solar panel, [0, 1500] W/m^2.
    """

    name: str = "scenario"
    description: str = ""
    seed: int = 0
    max_duration_s: float = 600.0
    world: World = field(default_factory=World)
    rates: Rates = field(default_factory=Rates)
    wind: Wind = field(default_factory=Wind)
    camera: Camera = field(default_factory=Camera)
    sensors: Sensors = field(default_factory=Sensors)
    items: dict[str, Item] = field(default_factory=dict)
    buildings: tuple[Building, ...] = ()
    stations: tuple[Station, ...] = ()
    drones: tuple[Drone, ...] = ()
    requests: tuple[Request, ...] = ()
    landmarks: tuple[Landmark, ...] = ()
    moving_obstacles: tuple[MovingObstacle, ...] = ()
    solar_irradiance_w_m2: float = 0.0

    # ----- loading ------------------------------------------------------------------------------------
    @classmethod
    def default(cls) -> Scenario:
        """The embedded default: 3 drones, 2 stations, a small city block."""
        text = resources.files("swarm").joinpath("scenarios", "default.toml").read_text("utf-8")
        return cls.from_dict(tomllib.loads(text))

    @classmethod
    def from_file(cls, path: str | Path) -> Scenario:
        """Read a scenario TOML file."""
        from swarm.io import read_toml

        return cls.from_dict(read_toml(path, field="scenario", what="a scenario .toml"))

    @classmethod
    def load(cls, scenario: str | Path | Scenario | None) -> Scenario:
        """A scenario object, a path, or ``None`` for the default."""
        if scenario is None:
            return cls.default()
        if isinstance(scenario, Scenario):
            return scenario
        return cls.from_file(scenario)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Scenario:
        """Parse and validate the TOML schema."""
        scenario = _parse(cls, data, "")
        scenario = _fill_names(scenario)
        validate(scenario)
        return scenario

    def to_dict(self) -> dict[str, Any]:
        """The TOML schema as plain data (``from_dict(to_dict())`` round-trips)."""
        return _unparse(self)

    def with_overrides(self, overrides: dict[str, Any]) -> Scenario:
        """A copy with dotted keys replaced, e.g. ``{"wind.gust_std_m_s": 1.0, "drones.0.charge": 0.5}``.

        The special key ``num_drones`` resizes the fleet (see :func:`with_num_drones`).
        """
        data = copy.deepcopy(self.to_dict())
        num = None
        for key, value in overrides.items():
            if key == "num_drones":
                if isinstance(value, bool) or not isinstance(value, int | str):
                    raise SwarmInputError("num_drones", f"expected an integer, got {value!r}", "e.g. 5")
                try:
                    num = int(value)
                except ValueError:
                    raise SwarmInputError(
                        "num_drones", f"expected an integer, got {value!r}", "e.g. 5"
                    ) from None
                continue
            _set_dotted(data, key, value)
        out = Scenario.from_dict(data)
        return with_num_drones(out, num) if num is not None else out


# ------------------------------------------------------------------------------------------------------
# generic parsing from the dataclass fields
# ------------------------------------------------------------------------------------------------------
_TYPE_NAMES = {float: "a number", int: "an integer", str: "a string", bool: "true or false"}


def _type_error(where: str, expected: str, value: Any) -> SwarmInputError:
    return SwarmInputError(where, f"expected {expected}, got {value!r}", f"write {expected}")


def _parse_value(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise _type_error(where, "a table", value)
        return _parse(tp, value, where)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise _type_error(where, "a number", value)
        if isinstance(value, int) and abs(value) > 1e300:
            raise SwarmInputError(where, "is far too large", "write a number in the documented range")
        if not math.isfinite(value):
            raise SwarmInputError(where, "must be finite", "write a finite number")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _type_error(where, "an integer", value)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise _type_error(where, "a string", value)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise _type_error(where, "true or false", value)
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise _type_error(where, "a list", value)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_parse_value(args[0], v, f"{where}[{k}]") for k, v in enumerate(value))
        if len(value) != len(args):
            raise SwarmInputError(
                where, f"expected {len(args)} values, got {len(value)}", f"give {len(args)} values"
            )
        return tuple(
            _parse_value(a, v, f"{where}[{k}]") for k, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin is dict:
        key_tp, val_tp = typing.get_args(tp)
        if not isinstance(value, dict):
            raise _type_error(where, "a table", value)
        return {
            str(k): _parse_value(val_tp, v, f"{where}.{k}")
            for k, v in value.items()
            if not str(k).startswith("_")
        }
    if origin in (types.UnionType, typing.Union):
        raise TypeError(f"unions are not in the schema ({where})")
    raise TypeError(f"unsupported schema type {tp!r} at {where}")


@functools.cache
def _schema(cls: type) -> tuple[dict[str, Any], dict[str, dataclasses.Field]]:
    return typing.get_type_hints(cls), {f.name: f for f in dataclasses.fields(cls)}


def _parse(cls: type, data: dict[str, Any], where: str) -> Any:
    hints, fields = _schema(cls)
    kwargs = {}
    for key, value in data.items():
        if key.startswith("_"):
            continue
        path = f"{where}.{key}" if where else key
        if key not in fields:
            close = [k for k in fields if k[:3] == key[:3]]
            hint = f"did you mean {close[0]!r}?" if close else f"use one of {', '.join(fields)}"
            raise SwarmInputError(path, "unknown key", hint)
        kwargs[key] = _parse_value(hints[key], value, path)
    for name, f in fields.items():
        if (
            name not in kwargs
            and f.default is dataclasses.MISSING
            and f.default_factory is dataclasses.MISSING
        ):
            raise SwarmInputError(f"{where}.{name}" if where else name, "missing", f"add {name} = ...")
    return cls(**kwargs)


def _unparse(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj):
        return {f.name: _unparse(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [_unparse(v) for v in obj]
    if isinstance(obj, dict):
        return {k: _unparse(v) for k, v in obj.items()}
    return obj


def _list_index(node: list, part: str, key: str) -> int:
    if not part.isdigit() or int(part) >= len(node):
        raise SwarmInputError(
            key, f"{part!r} is not an index of a list of {len(node)}", "check the dotted path"
        )
    return int(part)


def _set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    node: Any = data
    for k, part in enumerate(parts[:-1]):
        if isinstance(node, list):
            nxt = node[_list_index(node, part, key)]
        elif isinstance(node, dict):
            nxt = node.get(part)
        else:
            nxt = None
        if nxt is None:
            raise SwarmInputError(key, f"no such key {'.'.join(parts[: k + 1])!r}", "check the dotted path")
        node = nxt
    last = parts[-1]
    if isinstance(node, list):
        node[_list_index(node, last, key)] = value
    else:
        if last not in node:
            raise SwarmInputError(key, "no such key", "check the dotted path against the scenario schema")
        node[last] = value


def _fill_names(sc: Scenario) -> Scenario:
    drones = tuple(
        d if d.name else dataclasses.replace(d, name=f"drone_{i}") for i, d in enumerate(sc.drones)
    )
    return dataclasses.replace(sc, drones=drones)


# ------------------------------------------------------------------------------------------------------
# semantic validation
# ------------------------------------------------------------------------------------------------------
#: Upper limits of the schema (the ranges each docstring above states); beyond them a value is not a typo-free
#: scenario of this simulator but a mistake, and would hang, overflow or exhaust memory.
MAX_SEED = 2**63 - 1
MAX_DURATION_S = 86_400.0
MAX_WORLD_M = 10_000.0
MAX_CEILING_M = 500.0
MAX_CONTROL_HZ = 2_000.0
MIN_CONTROL_HZ = 10.0
MAX_ENV_STEP_S = 10.0
MAX_SENSOR_HZ = 2_000.0
MAX_CAMERA_HZ = 120.0
MAX_WIND_M_S = 30.0
MAX_GUST_STD_M_S = 15.0
MAX_TIME_CONSTANT_S = 3_600.0
MIN_CAMERA_PX, MAX_CAMERA_PX = 8, 4_096
MAX_ITEM_KG = 1_000.0
MAX_BUILDING_HEIGHT_M = 1_000.0
MAX_CHARGE_POWER_W = 100_000.0
MAX_RANGE_M = 1_000_000.0
MAX_COUNT = 1_000_000
MAX_SPEED_M_S = 100.0
MAX_RADIUS_M = 100.0
MAX_IRRADIANCE_W_M2 = 1_500.0
MAX_DRONES = 100_000


def _positive(value: float, where: str, what: str = "must be positive") -> None:
    if value <= 0:
        raise SwarmInputError(where, f"{what}, got {value}", "give a value > 0")


def _range(value: float, where: str, lo: float, hi: float, unit: str = "", *, lo_open: bool = False) -> None:
    """``lo <= value <= hi`` (``lo < value`` with ``lo_open``), else one line stating the range."""
    if (value > lo if lo_open else value >= lo) and value <= hi:
        return
    u = f" {unit}" if unit else ""
    bracket = "(" if lo_open else "["
    shown = (
        f"{value:g}"
        if isinstance(value, float) or abs(value) < 10**15
        else f"an integer of {len(str(abs(value)))} digits"
    )
    raise SwarmInputError(where, f"{shown}{u} is outside the range {bracket}{lo:g}, {hi:g}]{u}",
                          f"give a value {'>' if lo_open else '>='} {lo:g} and <= {hi:g}{u}")  # fmt: skip


def _inside_building(sc: Scenario, x: float, y: float, z: float, margin: float) -> Building | None:
    for b in sc.buildings:
        if b.contains(x, y, z, margin):
            return b
    return None


def _in_world(sc: Scenario, x: float, y: float, where: str) -> None:
    sx, sy = sc.world.size_m
    if not (0.0 <= x <= sx and 0.0 <= y <= sy):
        raise SwarmInputError(where, f"({x:g}, {y:g}) is outside the world 0..{sx:g} x 0..{sy:g} m",
                              "move it inside or enlarge world.size_m")  # fmt: skip


def _unique(names: list[str], where: str) -> None:
    seen = set()
    for k, n in enumerate(names):
        if n in seen:
            raise SwarmInputError(f"{where}[{k}].name", f"{n!r} appears twice", "give each a unique name")
        seen.add(n)


@functools.cache
def _preset_names() -> tuple[str, ...]:
    from swarm.world.airframe import preset_names

    return tuple(preset_names())


@functools.lru_cache(maxsize=64)
def _cached_airframe(name_or_path: str, stamp: tuple[int, int]) -> Any:
    from swarm.world.airframe import Airframe

    return Airframe.load(name_or_path)


def airframe_of(drone: Drone, where: str = "drones[0]") -> Any:
    """The drone's :class:`~swarm.world.airframe.Airframe` (cached), or one line when its file is not one."""
    name = drone.airframe
    presets = _preset_names()
    if name in presets:
        return _cached_airframe(name, (0, 0))
    path = Path(name)
    if not path.is_file():
        raise SwarmInputError(f"{where}.airframe", f"{name!r} is neither a preset nor a file",
                              f"use one of {', '.join(presets)} or a path to an airframe .toml")  # fmt: skip
    st = path.stat()
    try:
        return _cached_airframe(name, (st.st_mtime_ns, st.st_size))
    except SwarmInputError as exc:
        raise SwarmInputError(f"{where}.airframe", f"{name!r} is not a usable airframe file ({exc})",
                              f"use one of {', '.join(presets)} or an airframe .toml (see `swarm airframe`)",
                              ) from None  # fmt: skip


def _check_start_separation(sc: Scenario, widths: list[float]) -> None:
    """No two drones start closer than half their two rotor spans (a sweep along x: near-linear in the fleet)."""
    starts = [d.start_m for d in sc.drones]
    order = sorted(range(len(starts)), key=lambda i: starts[i][0])
    reach = max(widths)
    for a, k in enumerate(order):
        for j in order[a + 1 :]:
            if starts[j][0] - starts[k][0] >= reach:
                break
            gap = 0.5 * (widths[k] + widths[j])
            if math.dist(starts[k], starts[j]) < gap:
                first, second = sorted((k, j))
                raise SwarmInputError(f"drones[{second}].start_m", f"drones {sc.drones[first].name!r} and "
                                      f"{sc.drones[second].name!r} start {math.dist(starts[k], starts[j]):.2f} m "
                                      f"apart, closer than their rotors allow ({gap:.2f} m)", "move one of them")  # fmt: skip


#: How far outside a face a wall-mounted point may lie, and how far from the face's ends it must be.
WALL_POINT_MAX_OFFSET_M, WALL_POINT_END_CLEARANCE_M = 0.3, 1.0


def facade_of(sc: Scenario, xy: tuple[float, float]) -> tuple[Building, tuple[float, float]] | None:
    """The building whose face a wall-mounted point lies on, and that face's outward normal (None: none)."""
    best = None
    for b in sc.buildings:
        d, end, normal = b.nearest_face(*xy)
        if -1e-9 <= d <= WALL_POINT_MAX_OFFSET_M and end >= WALL_POINT_END_CLEARANCE_M:
            if best is None or d < best[0]:
                best = (d, b, normal)
    return None if best is None else (best[1], best[2])


def _check_wall_request(sc: Scenario, r: Request, wr: str, frames: list) -> None:
    """A wall-mounted point: on a facade, a camera to close on it, a standoff the rotors and camera allow."""
    from swarm.world.camera import drone_camera

    _range(r.wall_standoff_m, f"{wr}.wall_standoff_m", 0.5, 3.0, "m")
    _range(r.wall_height_m, f"{wr}.wall_height_m", 0.3, 2.5, "m")
    if not sc.camera.enabled:
        raise SwarmInputError(f"{wr}.wall_standoff_m", "a wall-mounted point is approached with the camera, "
                              "which is off", "set [camera] enabled = true (in_observations = false keeps it cheap)")  # fmt: skip
    if facade_of(sc, r.position_m) is None:
        raise SwarmInputError(f"{wr}.position_m", f"({r.position_m[0]:g}, {r.position_m[1]:g}) is on no building "
                              f"face (a wall-mounted point lies within {WALL_POINT_MAX_OFFSET_M:g} m outside a "
                              f"face and {WALL_POINT_END_CLEARANCE_M:g} m from its ends)",
                              "move it onto a facade, or set wall_standoff_m = 0 for a street site")  # fmt: skip
    span = max(f.width_m for f in frames)
    if r.wall_standoff_m < 0.5 * span + 0.2:
        raise SwarmInputError(f"{wr}.wall_standoff_m", f"{r.wall_standoff_m:g} m puts the rotors (half span "
                              f"{0.5 * span:.2f} m) within 0.2 m of the wall", f"give at least {0.5 * span + 0.2:.2f} m")  # fmt: skip
    cam = drone_camera(sc.camera.width_px, sc.camera.height_px, math.radians(sc.camera.fov_y_deg))
    nearest = cam.nearest_ground_in_view_m(r.wall_height_m)
    if r.wall_standoff_m < nearest + 0.05:
        raise SwarmInputError(f"{wr}.wall_standoff_m", f"at {r.wall_standoff_m:g} m and {r.wall_height_m:g} m high "
                              f"the camera cannot see the wall's foot (its view reaches the ground from "
                              f"{nearest:.2f} m on)", f"give at least {nearest + 0.05:.2f} m, a lower "
                              "wall_height_m or a larger [camera] fov_y_deg")  # fmt: skip


def validate(sc: Scenario) -> None:
    """Check meaning and physical plausibility beyond types; raise :class:`SwarmInputError` on the first problem.

    The ranges are those stated in the dataclass docstrings (the ``MAX_*`` constants of this module).
    """
    _range(sc.seed, "seed", 0, MAX_SEED)
    _range(sc.max_duration_s, "max_duration_s", 0.0, MAX_DURATION_S, "s", lo_open=True)
    w = sc.world
    _range(w.size_m[0], "world.size_m[0]", 0.0, MAX_WORLD_M, "m", lo_open=True)
    _range(w.size_m[1], "world.size_m[1]", 0.0, MAX_WORLD_M, "m", lo_open=True)
    _range(w.ceiling_m, "world.ceiling_m", 0.0, MAX_CEILING_M, "m", lo_open=True)
    if not 0 < w.cruise_altitude_m < w.ceiling_m:
        raise SwarmInputError(
            "world.cruise_altitude_m", "must be between 0 and the ceiling", "e.g. 1.8 (5.9 ft)"
        )
    _range(sc.sensors.imu_noise_scale, "sensors.imu_noise_scale", 0.0, 1000.0, "")
    _range(w.layer_spacing_m, "world.layer_spacing_m", 0.0, w.ceiling_m, "m")
    if (
        w.cruise_altitude_m - w.layer_spacing_m <= 0.3
        or w.cruise_altitude_m + w.layer_spacing_m >= w.ceiling_m
    ):
        raise SwarmInputError("world.layer_spacing_m", f"the cruise layers {w.cruise_altitude_m:g} +- "
                              f"{w.layer_spacing_m:g} m leave 0.3 m .. the ceiling ({w.ceiling_m:g} m)",
                              "use a smaller spacing or move cruise_altitude_m")  # fmt: skip
    r = sc.rates
    _range(r.control_hz, "rates.control_hz", MIN_CONTROL_HZ, MAX_CONTROL_HZ, "Hz")
    _range(r.env_step_s, "rates.env_step_s", 1.0 / r.control_hz, MAX_ENV_STEP_S, "s")
    _range(r.imu_hz, "rates.imu_hz", 0.0, MAX_SENSOR_HZ, "Hz", lo_open=True)
    _range(r.camera_hz, "rates.camera_hz", 0.0, MAX_CAMERA_HZ, "Hz", lo_open=True)
    _range(r.slam_hz, "rates.slam_hz", 0.0, MAX_SENSOR_HZ, "Hz", lo_open=True)
    steps = r.env_step_s * r.control_hz
    if abs(steps - round(steps)) > 1e-6:
        raise SwarmInputError("rates.env_step_s", "is not a whole number of controller periods",
                              "make env_step_s * control_hz an integer")  # fmt: skip
    for j, v in enumerate(sc.wind.mean_m_s):
        _range(v, f"wind.mean_m_s[{j}]", -MAX_WIND_M_S, MAX_WIND_M_S, "m/s")
    if sc.wind.gust_std_m_s < 0:
        raise SwarmInputError("wind.gust_std_m_s", "must not be negative", "give a value >= 0")
    _range(sc.wind.gust_std_m_s, "wind.gust_std_m_s", 0.0, MAX_GUST_STD_M_S, "m/s")
    _range(sc.wind.gust_time_constant_s, "wind.gust_time_constant_s", 0.0, MAX_TIME_CONSTANT_S, "s",
           lo_open=True)  # fmt: skip
    _range(sc.camera.width_px, "camera.width_px", MIN_CAMERA_PX, MAX_CAMERA_PX, "px")
    _range(sc.camera.height_px, "camera.height_px", MIN_CAMERA_PX, MAX_CAMERA_PX, "px")
    if not 1.0 <= sc.camera.fov_y_deg <= 170.0:
        raise SwarmInputError(
            "camera.fov_y_deg", f"{sc.camera.fov_y_deg} is not a usable field of view", "use 1-170"
        )
    s = sc.sensors
    _range(s.detector_range_m, "sensors.detector_range_m", 0.0, 1_000.0, "m", lo_open=True)
    _range(s.detector_fov_deg, "sensors.detector_fov_deg", 0.0, 360.0, "deg", lo_open=True)
    _range(s.range_sigma_m, "sensors.range_sigma_m", 0.0, 100.0, "m", lo_open=True)
    _range(s.bearing_sigma_deg, "sensors.bearing_sigma_deg", 0.0, 180.0, "deg", lo_open=True)
    _range(
        s.communication_radius_m, "sensors.communication_radius_m", 0.0, 10 * MAX_WORLD_M, "m", lo_open=True
    )
    if not 0.0 <= s.miss_probability < 1.0:
        raise SwarmInputError("sensors.miss_probability", "must be in [0, 1)", "e.g. 0.05")
    if s.clutter_rate < 0:
        raise SwarmInputError("sensors.clutter_rate", "must not be negative", "e.g. 0.1")
    _range(s.clutter_rate, "sensors.clutter_rate", 0.0, 1_000.0)
    for j, v in enumerate(s.odometry_sigma):
        _range(v, f"sensors.odometry_sigma[{j}]", 0.0, 10.0)
    for name, item in sc.items.items():
        _positive(item.weight_kg, f"items.{name}.weight_kg", "a mass must be positive")
        _range(item.weight_kg, f"items.{name}.weight_kg", 0.0, MAX_ITEM_KG, "kg", lo_open=True)
    _unique([b.name for b in sc.buildings], "buildings")
    for k, b in enumerate(sc.buildings):
        for j, v in enumerate(b.size_m):
            _positive(v, f"buildings[{k}].size_m[{j}]")
            hi = MAX_BUILDING_HEIGHT_M if j == 2 else 2 * MAX_WORLD_M
            _range(v, f"buildings[{k}].size_m[{j}]", 0.0, hi, "m", lo_open=True)
        _range(b.yaw_deg, f"buildings[{k}].yaw_deg", -360.0, 360.0, "deg")
        if any(not 0.0 <= c <= 1.0 for c in b.color):
            raise SwarmInputError(
                f"buildings[{k}].color", "components must be in 0..1", "e.g. [0.7, 0.3, 0.3]"
            )
        _in_world(sc, *b.center_m, f"buildings[{k}].center_m")
    _unique([st.name for st in sc.stations], "stations")
    for k, st in enumerate(sc.stations):
        x, y, z = st.position_m
        _in_world(sc, x, y, f"stations[{k}].position_m")
        if not 0.0 <= z < w.ceiling_m:
            raise SwarmInputError(f"stations[{k}].position_m", f"z = {z:g} m is "
                                  f"{'below the ground' if z < 0 else 'at or above the ceiling'}",
                                  f"give 0 <= z < {w.ceiling_m:g} (world.ceiling_m)")  # fmt: skip
        b = _inside_building(sc, x, y, z, 0.5)
        if b:
            raise SwarmInputError(f"stations[{k}].position_m", f"the station is inside building {b.name!r}",
                                  "move it outside the footprint")  # fmt: skip
        if st.charge_power_w < 0:
            raise SwarmInputError(
                f"stations[{k}].charge_power_w", "must not be negative", "give a power >= 0 W"
            )
        _range(st.charge_power_w, f"stations[{k}].charge_power_w", 0.0, MAX_CHARGE_POWER_W, "W")
        for it in st.supplies:
            if it not in sc.items:
                raise SwarmInputError(
                    f"stations[{k}].supplies", f"unknown item {it!r}", "declare it under [items]"
                )
    if not sc.drones:
        raise SwarmInputError("drones", "no drones", "add at least one [[drones]] table")
    if len(sc.drones) > MAX_DRONES:
        raise SwarmInputError("drones", f"{len(sc.drones)} drones", f"use at most {MAX_DRONES}")
    _unique([d.name for d in sc.drones], "drones")
    frames = []
    for k, d in enumerate(sc.drones):
        wd = f"drones[{k}]"
        af = airframe_of(d, wd)
        frames.append(af)
        x, y, z = d.start_m
        _in_world(sc, x, y, f"{wd}.start_m")
        if z < 0:
            raise SwarmInputError(f"{wd}.start_m", f"z = {z} is below the ground", "give z >= 0")
        if z >= w.ceiling_m:
            raise SwarmInputError(f"{wd}.start_m", f"z = {z:g} m is at or above the ceiling ({w.ceiling_m:g} m)",
                                  "start below world.ceiling_m")  # fmt: skip
        b = _inside_building(sc, x, y, z, 0.4)
        if b:
            raise SwarmInputError(f"{wd}.start_m", f"the drone starts inside building {b.name!r}",
                                  "move it outside the footprint")  # fmt: skip
        _range(d.yaw_deg, f"{wd}.yaw_deg", -360.0, 360.0, "deg")
        if not 0.0 < d.charge <= 1.0:
            raise SwarmInputError(
                f"{wd}.charge", f"{d.charge} is not a state of charge", "give a value in (0, 1]"
            )
        if d.capacity_kg < 0:
            raise SwarmInputError(
                f"{wd}.capacity_kg", "a mass must not be negative", "give a value >= 0 (0: default)"
            )
        if af.max_payload_kg > 0 and d.capacity_kg > af.max_payload_kg:
            raise SwarmInputError(f"{wd}.capacity_kg", f"{d.capacity_kg:g} kg is over the airframe "
                                  f"{af.name!r}'s max_payload_kg of {af.max_payload_kg:g} kg",
                                  f"give at most {af.max_payload_kg:g} kg (0: the airframe's)")  # fmt: skip
        if d.max_range_m < 0:
            raise SwarmInputError(
                f"{wd}.max_range_m", "must not be negative", "give a value >= 0 (0: derived)"
            )
        _range(d.max_range_m, f"{wd}.max_range_m", 0.0, MAX_RANGE_M, "m")
        if d.rotor_failure_s >= 0:
            _range(d.rotor_failure_s, f"{wd}.rotor_failure_s", 0.0, MAX_DURATION_S, "s")
        load_kg = 0.0
        for it, n in d.load.items():
            if it not in sc.items:
                raise SwarmInputError(f"{wd}.load.{it}", "unknown item", "declare it under [items]")
            if n < 0:
                raise SwarmInputError(f"{wd}.load.{it}", f"count {n} is negative", "give a count >= 0")
            _range(n, f"{wd}.load.{it}", 0, MAX_COUNT)
            load_kg += n * sc.items[it].weight_kg
        capacity = d.capacity_kg or af.max_payload_kg
        if load_kg > capacity + 1e-9:
            raise SwarmInputError(f"{wd}.load", f"{load_kg:g} kg aboard is over the drone's payload capacity of "
                                  f"{capacity:g} kg (airframe {af.name!r})",
                                  "load less, or use an airframe with a larger max_payload_kg")  # fmt: skip
    _check_start_separation(sc, [f.width_m for f in frames])
    _unique([r.name for r in sc.requests], "requests")
    for k, r in enumerate(sc.requests):
        wr = f"requests[{k}]"
        _in_world(sc, *r.position_m, f"{wr}.position_m")
        if r.wall_standoff_m != 0.0:
            _check_wall_request(sc, r, wr, frames)
            b = None
        else:
            b = _inside_building(sc, *r.position_m, 0.0, 0.5)
        if b:
            raise SwarmInputError(f"{wr}.position_m", f"the site is inside building {b.name!r}",
                                  "move it to a street or a roof-free spot")  # fmt: skip
        if not r.items:
            raise SwarmInputError(f"{wr}.items", "no items", "give e.g. items = { medkit = 1 }")
        for it, n in r.items.items():
            if it not in sc.items:
                raise SwarmInputError(f"{wr}.items.{it}", "unknown item", "declare it under [items]")
            if n == 0:
                raise SwarmInputError(
                    f"{wr}.items.{it}", "count is 0", "positive to deliver, negative to pick up"
                )
            _range(n, f"{wr}.items.{it}", -MAX_COUNT, MAX_COUNT)
        if r.arrival_s < 0:
            raise SwarmInputError(f"{wr}.arrival_s", "must not be negative", "give a time >= 0 s")
        _range(r.arrival_s, f"{wr}.arrival_s", 0.0, MAX_DURATION_S, "s")
    for k, m in enumerate(sc.moving_obstacles):
        _positive(m.speed_m_s, f"moving_obstacles[{k}].speed_m_s")
        _positive(m.radius_m, f"moving_obstacles[{k}].radius_m")
        _range(m.speed_m_s, f"moving_obstacles[{k}].speed_m_s", 0.0, MAX_SPEED_M_S, "m/s", lo_open=True)
        _range(m.radius_m, f"moving_obstacles[{k}].radius_m", 0.0, MAX_RADIUS_M, "m", lo_open=True)
    _range(sc.solar_irradiance_w_m2, "solar_irradiance_w_m2", 0.0, MAX_IRRADIANCE_W_M2, "W/m^2")


# ------------------------------------------------------------------------------------------------------
# fleet size
# ------------------------------------------------------------------------------------------------------
def with_num_drones(sc: Scenario, num_drones: int | None) -> Scenario:
    """Resize the fleet: keep the first drones, or add drones parked around the stations in turn.

    Added drones copy the first drone's airframe and charge, carry nothing, are named ``drone_i`` and stand on
    free grid spots (1.5 m apart) nearest their station.
    """
    if num_drones is None or num_drones == len(sc.drones):
        return sc
    if num_drones < 1 or num_drones > MAX_DRONES:
        raise SwarmInputError(
            "num_drones", f"{num_drones} is not a fleet size", f"give an integer 1..{MAX_DRONES}"
        )
    drones = list(sc.drones[:num_drones])
    if len(drones) < num_drones and not sc.stations:
        raise SwarmInputError("num_drones", "extra drones are placed at stations, but there are none",
                              "add a [[stations]] table or list the drones")  # fmt: skip
    spacing = 1.5
    offsets = sorted(
        ((i * spacing, j * spacing) for i in range(-24, 25) for j in range(-24, 25) if (i, j) != (0, 0)),
        key=lambda o: (o[0] ** 2 + o[1] ** 2, o),
    )
    cells: dict[tuple[int, int], list[tuple[float, float]]] = {}  # spatial hash of the taken spots

    def _take(x: float, y: float) -> None:
        cells.setdefault((int(x // spacing), int(y // spacing)), []).append((x, y))

    def _free(x: float, y: float) -> bool:
        cx, cy = int(x // spacing), int(y // spacing)
        return all(
            (x - a) ** 2 + (y - b) ** 2 >= (0.9 * spacing) ** 2
            for i in (cx - 1, cx, cx + 1)
            for j in (cy - 1, cy, cy + 1)
            for a, b in cells.get((i, j), ())
        )

    for d in drones:
        _take(d.start_m[0], d.start_m[1])
    sx, sy = sc.world.size_m
    template = sc.drones[0]
    k = 0
    cursor = [0] * len(sc.stations)  # spots only get taken: each station's search resumes where it stopped
    while len(drones) < num_drones:
        s_idx = k % len(sc.stations)
        st = sc.stations[s_idx]
        for c in range(cursor[s_idx], len(offsets)):
            ox, oy = offsets[c]
            cursor[s_idx] = c + 1
            x, y = st.position_m[0] + ox, st.position_m[1] + oy
            free = _free(x, y)
            if (
                free
                and 0.5 <= x <= sx - 0.5
                and 0.5 <= y <= sy - 0.5
                and not _inside_building(sc, x, y, 0.0, 0.6)
            ):
                break
        else:
            raise SwarmInputError(
                "num_drones", f"no free parking spot for {num_drones} drones", "use fewer drones"
            )
        _take(x, y)
        drones.append(
            dataclasses.replace(template, name=f"drone_{len(drones)}", start_m=(x, y, 0.1), load={})
        )
        k += 1
    out = dataclasses.replace(sc, drones=tuple(drones))
    validate(out)
    return out
