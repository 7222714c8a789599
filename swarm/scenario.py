"""Scenarios: a TOML file read into frozen dataclasses that *are* its schema.

Every table and key of a scenario file is a dataclass and field below, with the same name, so the dataclasses
document the format (and ``Scenario.to_dict()`` writes it back). A bad file stops with one line naming the
field and the fix (:class:`swarm.errors.SwarmInputError`), e.g.::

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
        size_m: Extent (x, y) of the area, from the origin; drones leaving it are out of bounds.
        ceiling_m: Highest allowed altitude.
        cruise_altitude_m: Cruise height of scripted missions (paper section 2: 5-7 ft = 1.52-2.13 m).
        layer_spacing_m: Altitude separation between drones' cruise layers.
    """

    size_m: tuple[float, float] = (80.0, 80.0)
    ceiling_m: float = 30.0
    cruise_altitude_m: float = 1.8
    layer_spacing_m: float = 0.3


@dataclass(frozen=True)
class Rates:
    """Rates of the parts that run on a clock.

    Attributes:
        control_hz: Controller rate (Drake integrates the plant continuously between updates).
        env_step_s: Simulated seconds one ``env.step`` advances.
        imu_hz: IMU sample rate.
        camera_hz: Camera frame rate (when the camera is enabled).
        slam_hz: SLAM update rate (odometry + landmark detections).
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
        mean_m_s: Steady wind velocity (world frame).
        gust_std_m_s: Standard deviation of the gust velocity (per horizontal axis; half of it vertically).
        gust_time_constant_s: Correlation time of the gusts.
    """

    mean_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    gust_time_constant_s: float = 2.0


@dataclass(frozen=True)
class Camera:
    """The forward camera on every drone.

    Attributes:
        enabled: Render frames (costly; off for fast RL runs).
        width_px: Image width.
        height_px: Image height.
        fov_y_deg: Vertical field of view.
    """

    enabled: bool = False
    width_px: int = 160
    height_px: int = 120
    fov_y_deg: float = 60.0


@dataclass(frozen=True)
class Sensors:
    """Noise of the sensors the drones carry.

    Attributes:
        detector_range_m: Landmark detector range.
        detector_fov_deg: Landmark detector horizontal field of view.
        range_sigma_m: Range noise.
        bearing_sigma_deg: Bearing noise.
        miss_probability: Chance a visible landmark is not detected.
        clutter_rate: Mean false detections per scan.
        odometry_sigma: Odometry noise [vx m/s, vy m/s, yaw rate rad/s].
        communication_radius_m: Drones see each other within this distance.
        imu_noise_scale: One multiplier on every IMU noise density and bias random walk (1.0: the Bosch
            BMI088 figures of :class:`swarm.world.sensors.ImuConfig`; 0..1000).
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
        center_m: Footprint centre (x, y).
        size_m: Extent (x, y, height) before the yaw rotation.
        yaw_deg: Rotation of the footprint about z.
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


@dataclass(frozen=True)
class Station:
    """A ground vehicle: a charger and supply truck (the PDP's stations V).

    Attributes:
        name: Identifier.
        position_m: Landing pad (x, y, z).
        charge_power_w: Charging power into a landed drone's battery.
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
        weight_kg: Mass of one item.
    """

    weight_kg: float


@dataclass(frozen=True)
class Drone:
    """A delivery drone.

    Attributes:
        name: Identifier (the env names agents ``drone_i`` in this order).
        airframe: Airframe preset name or path to an airframe TOML file.
        start_m: Start position (x, y, z); z is the height of the body origin.
        yaw_deg: Start heading.
        charge: Initial state of charge (0..1].
        load: Items aboard at the start.
        capacity_kg: Payload capacity (0: the airframe's ``max_payload_kg``).
        max_range_m: Range on a full battery at cruise (0: derived from the battery at cruise speed).
        rotor_failure_s: Time at which rotor 1 fails (negative: never); a scenario option for fault tests.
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
        position_m: Site (x, y).
        items: Item counts: positive delivered there, negative picked up there.
        arrival_s: When the request appears on the board (0: at the start).
    """

    name: str
    position_m: tuple[float, float]
    items: dict[str, int] = field(default_factory=dict)
    arrival_s: float = 0.0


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
        speed_m_s: Speed along the segment.
        radius_m: Collision radius.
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
        seed: Default seed (``reset(seed=...)`` overrides it).
        max_duration_s: Episode time limit (truncation).
        world: The area.
        rates: Clocks.
        wind: Wind.
        camera: Camera.
        sensors: Sensor noise.
        items: Item kinds by name.
        buildings: Static boxes.
        stations: Chargers / supply trucks.
        drones: The fleet.
        requests: Requests (some may arrive later).
        landmarks: Extra landmarks.
        moving_obstacles: Moving obstacles.
        solar_irradiance_w_m2: Sunlight for drones with a solar panel.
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
                num = int(value)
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


def _parse(cls: type, data: dict[str, Any], where: str) -> Any:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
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


def _set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    node: Any = data
    for k, part in enumerate(parts[:-1]):
        nxt = node[int(part)] if isinstance(node, list) else node.get(part)
        if nxt is None:
            raise SwarmInputError(key, f"no such key {'.'.join(parts[: k + 1])!r}", "check the dotted path")
        node = nxt
    last = parts[-1]
    if isinstance(node, list):
        node[int(last)] = value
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
def _positive(value: float, where: str, what: str = "must be positive") -> None:
    if value <= 0:
        raise SwarmInputError(where, f"{what}, got {value}", "give a value > 0")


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


def validate(sc: Scenario) -> None:
    """Check meaning beyond types; raise :class:`SwarmInputError` on the first problem."""
    from swarm.world.airframe import preset_names

    _positive(sc.max_duration_s, "max_duration_s")
    _positive(sc.world.size_m[0], "world.size_m[0]")
    _positive(sc.world.size_m[1], "world.size_m[1]")
    _positive(sc.world.ceiling_m, "world.ceiling_m")
    if not 0 < sc.world.cruise_altitude_m < sc.world.ceiling_m:
        raise SwarmInputError(
            "world.cruise_altitude_m", "must be between 0 and the ceiling", "e.g. 1.8 (5.9 ft)"
        )
    if not (math.isfinite(sc.sensors.imu_noise_scale) and 0.0 <= sc.sensors.imu_noise_scale <= 1000.0):
        raise SwarmInputError("sensors.imu_noise_scale", f"{sc.sensors.imu_noise_scale} is not a noise scale",
                              "give a multiplier between 0 and 1000 (1.0: the BMI088 figures)")  # fmt: skip
    for name in ("control_hz", "env_step_s", "imu_hz", "camera_hz", "slam_hz"):
        _positive(getattr(sc.rates, name), f"rates.{name}")
    steps = sc.rates.env_step_s * sc.rates.control_hz
    if abs(steps - round(steps)) > 1e-6:
        raise SwarmInputError("rates.env_step_s", "is not a whole number of controller periods",
                              "make env_step_s * control_hz an integer")  # fmt: skip
    if sc.wind.gust_std_m_s < 0:
        raise SwarmInputError("wind.gust_std_m_s", "must not be negative", "give a value >= 0")
    _positive(sc.wind.gust_time_constant_s, "wind.gust_time_constant_s")
    _positive(sc.camera.width_px, "camera.width_px")
    _positive(sc.camera.height_px, "camera.height_px")
    if not 1.0 <= sc.camera.fov_y_deg <= 170.0:
        raise SwarmInputError(
            "camera.fov_y_deg", f"{sc.camera.fov_y_deg} is not a usable field of view", "use 1-170"
        )
    s = sc.sensors
    for name in (
        "detector_range_m",
        "detector_fov_deg",
        "range_sigma_m",
        "bearing_sigma_deg",
        "communication_radius_m",
    ):
        _positive(getattr(s, name), f"sensors.{name}")
    if not 0.0 <= s.miss_probability < 1.0:
        raise SwarmInputError("sensors.miss_probability", "must be in [0, 1)", "e.g. 0.05")
    if s.clutter_rate < 0:
        raise SwarmInputError("sensors.clutter_rate", "must not be negative", "e.g. 0.1")
    for name, item in sc.items.items():
        _positive(item.weight_kg, f"items.{name}.weight_kg", "a mass must be positive")
    _unique([b.name for b in sc.buildings], "buildings")
    for k, b in enumerate(sc.buildings):
        for j, v in enumerate(b.size_m):
            _positive(v, f"buildings[{k}].size_m[{j}]")
        if any(not 0.0 <= c <= 1.0 for c in b.color):
            raise SwarmInputError(
                f"buildings[{k}].color", "components must be in 0..1", "e.g. [0.7, 0.3, 0.3]"
            )
        _in_world(sc, *b.center_m, f"buildings[{k}].center_m")
    _unique([st.name for st in sc.stations], "stations")
    for k, st in enumerate(sc.stations):
        x, y, z = st.position_m
        _in_world(sc, x, y, f"stations[{k}].position_m")
        b = _inside_building(sc, x, y, z, 0.5)
        if b:
            raise SwarmInputError(f"stations[{k}].position_m", f"the station is inside building {b.name!r}",
                                  "move it outside the footprint")  # fmt: skip
        if st.charge_power_w < 0:
            raise SwarmInputError(
                f"stations[{k}].charge_power_w", "must not be negative", "give a power >= 0 W"
            )
        for it in st.supplies:
            if it not in sc.items:
                raise SwarmInputError(
                    f"stations[{k}].supplies", f"unknown item {it!r}", "declare it under [items]"
                )
    if not sc.drones:
        raise SwarmInputError("drones", "no drones", "add at least one [[drones]] table")
    _unique([d.name for d in sc.drones], "drones")
    presets = preset_names()
    for k, d in enumerate(sc.drones):
        w = f"drones[{k}]"
        if d.airframe not in presets and not Path(d.airframe).is_file():
            raise SwarmInputError(f"{w}.airframe", f"{d.airframe!r} is neither a preset nor a file",
                                  f"use one of {', '.join(presets)} or a path to an airframe .toml")  # fmt: skip
        x, y, z = d.start_m
        _in_world(sc, x, y, f"{w}.start_m")
        if z < 0:
            raise SwarmInputError(f"{w}.start_m", f"z = {z} is below the ground", "give z >= 0")
        b = _inside_building(sc, x, y, z, 0.4)
        if b:
            raise SwarmInputError(f"{w}.start_m", f"the drone starts inside building {b.name!r}",
                                  "move it outside the footprint")  # fmt: skip
        if not 0.0 < d.charge <= 1.0:
            raise SwarmInputError(
                f"{w}.charge", f"{d.charge} is not a state of charge", "give a value in (0, 1]"
            )
        if d.capacity_kg < 0:
            raise SwarmInputError(
                f"{w}.capacity_kg", "a mass must not be negative", "give a value >= 0 (0: default)"
            )
        if d.max_range_m < 0:
            raise SwarmInputError(
                f"{w}.max_range_m", "must not be negative", "give a value >= 0 (0: derived)"
            )
        for it, n in d.load.items():
            if it not in sc.items:
                raise SwarmInputError(f"{w}.load.{it}", "unknown item", "declare it under [items]")
            if n < 0:
                raise SwarmInputError(f"{w}.load.{it}", f"count {n} is negative", "give a count >= 0")
    _unique([r.name for r in sc.requests], "requests")
    for k, r in enumerate(sc.requests):
        w = f"requests[{k}]"
        _in_world(sc, *r.position_m, f"{w}.position_m")
        b = _inside_building(sc, *r.position_m, 0.0, 0.5)
        if b:
            raise SwarmInputError(f"{w}.position_m", f"the site is inside building {b.name!r}",
                                  "move it to a street or a roof-free spot")  # fmt: skip
        if not r.items:
            raise SwarmInputError(f"{w}.items", "no items", "give e.g. items = { medkit = 1 }")
        for it, n in r.items.items():
            if it not in sc.items:
                raise SwarmInputError(f"{w}.items.{it}", "unknown item", "declare it under [items]")
            if n == 0:
                raise SwarmInputError(
                    f"{w}.items.{it}", "count is 0", "positive to deliver, negative to pick up"
                )
        if r.arrival_s < 0:
            raise SwarmInputError(f"{w}.arrival_s", "must not be negative", "give a time >= 0 s")
    for k, m in enumerate(sc.moving_obstacles):
        _positive(m.speed_m_s, f"moving_obstacles[{k}].speed_m_s")
        _positive(m.radius_m, f"moving_obstacles[{k}].radius_m")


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
    if num_drones < 1:
        raise SwarmInputError("num_drones", f"{num_drones} is not a fleet size", "give an integer >= 1")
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
