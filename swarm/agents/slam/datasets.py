"""SLAM datasets: the ``.npz`` format, a seeded planar simulator and the Victoria Park loader.

The ``.npz`` format (outside tools read and write it):

==================  =========  ================================================================================
key                 shape      meaning
==================  =========  ================================================================================
``dt``              ()         step length (s)
``odometry``        (T, 3)     measured body-frame ``[vx, vy, yaw_rate]`` (m/s, m/s, rad/s) of each step
``odometry_sigma``  (3,)       its standard deviations
``obs_step``        (K,)       the step ``1..T`` after whose motion each observation was taken
``obs_range``       (K,)       range (m)
``obs_bearing``     (K,)       bearing (rad), body frame, counter-clockwise
``obs_landmark``    (K,)       true landmark id, or -1 for clutter (read only with ``--association known``)
``range_sigma``     ()         range noise (m)
``bearing_sigma``   ()         bearing noise (rad)
``initial_pose``    (3,)       ``[x, y, yaw]`` at step 0
==================  =========  ================================================================================

Other keys are ignored by the estimators; the simulator adds the ground truth ``true_poses`` (T+1, 3) and
``true_landmarks`` (N, 2).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from swarm.agents.slam.models import motion
from swarm.errors import SwarmInputError
from swarm.geometry import wrap_angle
from swarm.io import write_npz
from swarm.world.sensors import LandmarkDetector, LandmarkDetectorConfig

REQUIRED_KEYS: tuple[str, ...] = (
    "dt",
    "odometry",
    "odometry_sigma",
    "obs_step",
    "obs_range",
    "obs_bearing",
    "obs_landmark",
    "range_sigma",
    "bearing_sigma",
    "initial_pose",
)


@dataclass(frozen=True)
class SlamDataset:
    """A planar SLAM dataset (see the module docstring for the meaning of each field)."""

    dt: float
    odometry: np.ndarray
    odometry_sigma: np.ndarray
    obs_step: np.ndarray
    obs_range: np.ndarray
    obs_bearing: np.ndarray
    obs_landmark: np.ndarray
    range_sigma: float
    bearing_sigma: float
    initial_pose: np.ndarray
    true_poses: np.ndarray | None = None
    true_landmarks: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        """Number of motion steps ``T``."""
        return len(self.odometry)

    def scans(self) -> list[np.ndarray]:
        """Indices of the observations of each step ``0..T`` (step 0 has none)."""
        order = np.argsort(self.obs_step, kind="stable")
        bounds = np.searchsorted(self.obs_step[order], np.arange(self.n_steps + 2))
        return [order[bounds[t] : bounds[t + 1]] for t in range(self.n_steps + 1)]

    def strip_ids(self) -> SlamDataset:
        """The same data with every ``obs_landmark`` set to -1 (for unknown association)."""
        return _replace(self, obs_landmark=np.full_like(self.obs_landmark, -1))

    def prefix(self, n_steps: int) -> SlamDataset:
        """The first ``n_steps`` steps and their observations."""
        keep = self.obs_step <= n_steps
        tp = None if self.true_poses is None else self.true_poses[: n_steps + 1]
        return _replace(
            self,
            odometry=self.odometry[:n_steps],
            obs_step=self.obs_step[keep],
            obs_range=self.obs_range[keep],
            obs_bearing=self.obs_bearing[keep],
            obs_landmark=self.obs_landmark[keep],
            true_poses=tp,
        )


def _replace(ds: SlamDataset, **changes) -> SlamDataset:
    from dataclasses import replace

    return replace(ds, **changes)


def validate(ds: SlamDataset, source: str = "dataset") -> SlamDataset:
    """Check shapes and values; raise :class:`SwarmInputError` naming the field on the first problem."""

    def bad(key: str, problem: str, fix: str | None = None) -> None:
        raise SwarmInputError(f"{source}:{key}", problem, fix)

    if not (np.isfinite(ds.dt) and ds.dt > 0):
        bad("dt", f"must be a positive number of seconds, got {ds.dt}")
    if ds.odometry.ndim != 2 or ds.odometry.shape[1] != 3:
        bad("odometry", f"must have shape (T, 3), got {ds.odometry.shape}")
    if not np.all(np.isfinite(ds.odometry)):
        bad("odometry", "contains NaN or infinite values")
    if ds.odometry_sigma.shape != (3,) or not np.all(ds.odometry_sigma > 0):
        bad("odometry_sigma", f"must be 3 positive numbers, got {ds.odometry_sigma}")
    k = len(ds.obs_step)
    for key in ("obs_range", "obs_bearing", "obs_landmark"):
        arr = getattr(ds, key)
        if arr.shape != (k,):
            bad(key, f"must have shape ({k},) like obs_step, got {arr.shape}")
    if k and (ds.obs_step.min() < 1 or ds.obs_step.max() > ds.n_steps):
        bad("obs_step", f"must lie in 1..{ds.n_steps} (the step after whose motion it was seen)")
    if k and (not np.all(np.isfinite(ds.obs_range)) or ds.obs_range.min() <= 0):
        bad("obs_range", "must be positive and finite")
    if k and not np.all(np.isfinite(ds.obs_bearing)):
        bad("obs_bearing", "contains NaN or infinite values")
    for key in ("range_sigma", "bearing_sigma"):
        v = getattr(ds, key)
        if not (np.isfinite(v) and v > 0):
            bad(key, f"must be a positive number, got {v}")
    if ds.initial_pose.shape != (3,) or not np.all(np.isfinite(ds.initial_pose)):
        bad("initial_pose", f"must be 3 finite numbers [x, y, yaw], got {ds.initial_pose}")
    return ds


def load_dataset(path: str | os.PathLike[str]) -> SlamDataset:
    """Read and validate a dataset ``.npz``."""
    path = Path(path)
    if not path.is_file():
        raise SwarmInputError("DATA", f"no such file {str(path)!r}", "pass an existing .npz dataset")
    try:
        with np.load(path, allow_pickle=False) as f:
            raw = {key: f[key] for key in f.files}
    except Exception as exc:  # any unreadable file is bad input
        raise SwarmInputError(
            "DATA", f"cannot read {str(path)!r} as .npz ({exc})", "pass a numpy .npz file"
        ) from exc
    missing = [key for key in REQUIRED_KEYS if key not in raw]
    if missing:
        raise SwarmInputError(
            f"{path.name}", f"missing key(s) {', '.join(missing)}", "see `swarm slam --help` for the format"
        )
    try:
        ds = SlamDataset(
            dt=float(raw["dt"]),
            odometry=np.asarray(raw["odometry"], dtype=float),
            odometry_sigma=np.asarray(raw["odometry_sigma"], dtype=float).ravel(),
            obs_step=np.asarray(raw["obs_step"]).astype(int),
            obs_range=np.asarray(raw["obs_range"], dtype=float),
            obs_bearing=np.asarray(raw["obs_bearing"], dtype=float),
            obs_landmark=np.asarray(raw["obs_landmark"]).astype(int),
            range_sigma=float(raw["range_sigma"]),
            bearing_sigma=float(raw["bearing_sigma"]),
            initial_pose=np.asarray(raw["initial_pose"], dtype=float).ravel(),
            true_poses=raw.get("true_poses"),
            true_landmarks=raw.get("true_landmarks"),
        )
    except (TypeError, ValueError) as exc:
        raise SwarmInputError(
            f"{path.name}", f"a key has the wrong type ({exc})", "scalars must be numbers"
        ) from exc
    return validate(ds, path.name)


def save_dataset(path: str | os.PathLike[str], ds: SlamDataset) -> Path:
    """Write ``ds`` (and its ground truth, if any) to ``path`` atomically."""
    arrays = {key: getattr(ds, key) for key in REQUIRED_KEYS}
    if ds.true_poses is not None:
        arrays["true_poses"] = ds.true_poses
    if ds.true_landmarks is not None:
        arrays["true_landmarks"] = ds.true_landmarks
    return write_npz(path, **arrays)


@dataclass(frozen=True)
class SimConfig:
    """The planar simulator: a robot driving a loop among landmarks.

    Attributes:
        n_steps: Motion steps ``T``.
        dt: Step length (s).
        speed_mps: Forward speed.
        yaw_rate_rps: Turn rate (the loop radius is ``speed / yaw_rate``).
        n_landmarks: Landmarks scattered around the loop.
        landmark_band_m: Landmarks lie within this distance of the loop.
        min_separation_m: Minimum distance between landmarks.
        path_clearance_m: Landmarks keep at least this distance from the path (nothing stands on the road;
            range-bearing is very nonlinear at short range).
        odometry_sigma: Odometry noise ``[vx, vy, yaw_rate]`` (white).
        odometry_yaw_bias_rad_s: A bias added to every measured yaw rate at step 0 (rad/s; not in
            ``odometry_sigma``: the estimators are told only of the white noise).
        odometry_yaw_bias_walk_rad_s_sqrt_s: The bias then wanders as a random walk of this intensity.
        detector: Range-bearing detector (noise, field of view, misses, clutter).
    """

    n_steps: int = 200
    dt: float = 0.1
    speed_mps: float = 2.0
    yaw_rate_rps: float = 0.2
    n_landmarks: int = 30
    landmark_band_m: float = 6.0
    min_separation_m: float = 2.0
    path_clearance_m: float = 1.5
    odometry_sigma: tuple[float, float, float] = (0.1, 0.05, 0.02)
    odometry_yaw_bias_rad_s: float = 0.0
    odometry_yaw_bias_walk_rad_s_sqrt_s: float = 0.0
    detector: LandmarkDetectorConfig = field(default_factory=LandmarkDetectorConfig)


def simulate_dataset(config: SimConfig, rng: np.random.Generator) -> SlamDataset:
    """Simulate a planar robot among landmarks and its odometry and detections (with ground truth)."""
    c = config
    if c.n_steps < 1 or c.n_landmarks < 0:
        raise SwarmInputError("sim.n_steps", "need at least one step and a non-negative landmark count")
    radius = c.speed_mps / c.yaw_rate_rps if c.yaw_rate_rps else 1e9
    centre = np.array([0.0, radius])
    # Landmarks: rejection-sampled in a band around the circle, at least min_separation_m apart.
    lms: list[np.ndarray] = []
    tries = 0
    while len(lms) < c.n_landmarks and tries < 100000:
        tries += 1
        ang = rng.uniform(0, 2 * np.pi)
        off = rng.uniform(-c.landmark_band_m, c.landmark_band_m)
        if abs(off) < c.path_clearance_m:
            continue
        rad = radius + off
        p = centre + rad * np.array([np.sin(ang), -np.cos(ang)])
        if all(np.hypot(*(p - q)) >= c.min_separation_m for q in lms):
            lms.append(p)
    landmarks = np.array(lms).reshape(-1, 2)
    detector = LandmarkDetector(c.detector, landmarks)
    u_true = np.array([c.speed_mps, 0.0, c.yaw_rate_rps])
    poses = [np.zeros(3)]
    odo = np.empty((c.n_steps, 3))
    steps, rng_r, rng_b, ids = [], [], [], []
    sig = np.asarray(c.odometry_sigma, dtype=float)
    bias = float(c.odometry_yaw_bias_rad_s)
    biases = np.empty(c.n_steps)
    for t in range(1, c.n_steps + 1):
        new, _, _ = motion(poses[-1], u_true, c.dt)
        poses.append(new)
        odo[t - 1] = u_true + sig * rng.standard_normal(3)
        if (
            c.odometry_yaw_bias_walk_rad_s_sqrt_s > 0
        ):  # (no draw otherwise: the other regimes stay as they were)
            bias += c.odometry_yaw_bias_walk_rad_s_sqrt_s * np.sqrt(c.dt) * rng.standard_normal()
        odo[t - 1, 2] += bias
        biases[t - 1] = bias
        det = detector.detect(new, rng)
        steps += [t] * len(det)
        rng_r.append(det.ranges)
        rng_b.append(det.bearings)
        ids.append(det.ids)
    cat = np.concatenate
    return SlamDataset(
        dt=c.dt,
        odometry=odo,
        odometry_sigma=sig,
        obs_step=np.array(steps, dtype=int),
        obs_range=cat(rng_r) if rng_r else np.zeros(0),
        obs_bearing=cat(rng_b) if rng_b else np.zeros(0),
        obs_landmark=cat(ids).astype(int) if ids else np.zeros(0, int),
        range_sigma=c.detector.range_sigma_m,
        bearing_sigma=c.detector.bearing_sigma_rad,
        initial_pose=np.zeros(3),
        true_poses=np.array(poses),
        true_landmarks=landmarks,
        extra={"odometry_yaw_bias_rad_s": biases}
        if c.odometry_yaw_bias_rad_s or c.odometry_yaw_bias_walk_rad_s_sqrt_s
        else {},
    )


def victoria_park(path: str | os.PathLike[str] | None = None, *, strip_ids: bool = False) -> SlamDataset:
    """Load the Victoria Park dataset shipped with GTSAM (``findExampleDataFile("victoria_park.txt")``).

    Lines ``ODOMETRY i j dx dy dtheta c11 c12 c13 c22 c23 c33`` (relative pose of ``j`` in ``i``, covariance
    upper triangle) become one step each with ``dt = 1`` and odometry ``[dx, dy, dtheta]`` (the composition
    ``Pose2(i) * Pose2(dx, dy, dtheta)`` is exactly the motion model). Lines ``LANDMARK i j dx dy v1 v2 v3``
    (the tree's offset in the robot frame) become range ``hypot(dx, dy)`` and bearing ``atan2(dy, dx)``.
    The file's x-y covariance is isotropic, ``v1 I`` (m^2); its first-order range-bearing equivalent is
    ``range_sigma = sqrt(v1)`` and ``bearing_sigma = sqrt(v1) / r``, taken at the median range ``r`` of the
    sightings (about 12.5 m, giving 0.05 rad; GTSAM's ``load2D`` instead assumes 10 m and ``sqrt(v1 / 10)``).
    Node ids are shared by poses and trees;
    landmark ids are renumbered ``0..N-1`` in order of first sighting.
    """
    if path is None:
        import gtsam

        path = gtsam.utils.findExampleDataFile("victoria_park.txt")
    pose_step: dict[int, int] = {}
    odo: list[list[float]] = []
    odo_var: list[list[float]] = []
    obs: list[tuple[int, int, float, float]] = []
    lm_var: list[float] = []
    with open(path, encoding="utf-8") as f:
        for n, line in enumerate(f, 1):
            tok = line.split()
            if not tok:
                continue
            if tok[0] == "ODOMETRY":
                i, j = int(tok[1]), int(tok[2])
                if not pose_step:
                    pose_step[i] = 0
                if i not in pose_step or pose_step[i] != len(odo):
                    raise SwarmInputError(f"{path}:{n}", "odometry is not one chain of consecutive poses")
                pose_step[j] = len(odo) + 1
                odo.append([float(v) for v in tok[3:6]])
                c = [float(v) for v in tok[6:12]]
                odo_var.append([c[0], c[3], c[5]])
            elif tok[0] == "LANDMARK":
                i, j = int(tok[1]), int(tok[2])
                dx, dy = float(tok[3]), float(tok[4])
                obs.append((i, j, dx, dy))
                lm_var.append(float(tok[5]))
    lm_ids: dict[int, int] = {}
    steps, ranges, bearings, lids = [], [], [], []
    for i, j, dx, dy in obs:
        if i not in pose_step:
            raise SwarmInputError(f"{path}", f"LANDMARK seen from unknown pose {i}")
        steps.append(pose_step[i])
        ranges.append(np.hypot(dx, dy))
        bearings.append(np.arctan2(dy, dx))
        lids.append(lm_ids.setdefault(j, len(lm_ids)))
    v1 = float(np.median(lm_var))
    ds = SlamDataset(
        dt=1.0,
        odometry=np.array(odo),
        odometry_sigma=np.sqrt(np.median(np.array(odo_var), axis=0)),
        obs_step=np.array(steps, dtype=int),
        obs_range=np.array(ranges),
        obs_bearing=wrap_angle(np.array(bearings)),
        obs_landmark=np.array(lids, dtype=int),
        range_sigma=float(np.sqrt(v1)),
        bearing_sigma=float(np.sqrt(v1) / np.median(ranges)),
        initial_pose=np.zeros(3),
    )
    ds = validate(ds, "victoria_park")
    return ds.strip_ids() if strip_ids else ds


#: Test regimes for association without ids (each a :class:`SimConfig`; see :func:`regime_config`).
REGIMES: tuple[str, ...] = ("dense", "noisy", "cluttered", "long_loop")
#: A further regime, for the odometry self-calibration: the yaw rate carries a wandering bias.
BIASED_REGIME = "yaw_biased"


def regime_config(name: str) -> SimConfig:
    """A simulator configuration for one regime where association without ids is hard.

    * ``"dense"``: 80 landmarks at least 1.5 m apart in a 12 m band around a 10 m loop, seen within 6 m over a
      180 degree field of view (about 5 detections a step), two laps;
    * ``"noisy"``: 40 landmarks, odometry noise ``(0.2 m/s, 0.1 m/s, 0.04 rad/s)`` and range-bearing noise
      ``(0.25 m, 2.5 degrees)``, two laps;
    * ``"cluttered"``: 50 landmarks, 20 % misses and 1.5 clutter detections a scan, two laps;
    * ``"long_loop"``: 120 landmarks around a 40 m loop driven at 4 m/s, one lap and a half;
    * ``"yaw_biased"`` (:data:`BIASED_REGIME`): 40 landmarks, two laps, and a yaw-rate bias of 0.03 rad/s
      (1.5x the white yaw-rate sigma, 15 % of the turn rate) wandering at 0.005 rad/s per sqrt(s).
    """
    if name == "dense":
        det = LandmarkDetectorConfig(
            max_range_m=6.0, fov_rad=np.pi, range_sigma_m=0.1, bearing_sigma_rad=np.deg2rad(1.0)
        )
        return SimConfig(n_steps=630, n_landmarks=80, min_separation_m=1.5, detector=det)
    if name == "noisy":
        det = LandmarkDetectorConfig(
            max_range_m=10.0, fov_rad=np.pi, range_sigma_m=0.25, bearing_sigma_rad=np.deg2rad(2.5)
        )
        return SimConfig(
            n_steps=630, n_landmarks=40, min_separation_m=3.0, odometry_sigma=(0.2, 0.1, 0.04), detector=det
        )
    if name == "cluttered":
        det = LandmarkDetectorConfig(
            max_range_m=8.0,
            fov_rad=np.pi,
            range_sigma_m=0.1,
            bearing_sigma_rad=np.deg2rad(1.0),
            miss_prob=0.2,
            clutter_rate=1.5,
        )
        return SimConfig(n_steps=630, n_landmarks=50, min_separation_m=2.5, detector=det)
    if name == "long_loop":
        det = LandmarkDetectorConfig(
            max_range_m=10.0, fov_rad=np.pi, range_sigma_m=0.1, bearing_sigma_rad=np.deg2rad(1.0)
        )
        return SimConfig(
            n_steps=950,
            speed_mps=4.0,
            yaw_rate_rps=0.1,
            n_landmarks=120,
            min_separation_m=2.5,
            landmark_band_m=8.0,
            detector=det,
        )
    if name == BIASED_REGIME:
        det = LandmarkDetectorConfig(
            max_range_m=8.0, fov_rad=np.pi, range_sigma_m=0.1, bearing_sigma_rad=np.deg2rad(1.0)
        )
        return SimConfig(
            n_steps=630,
            n_landmarks=40,
            min_separation_m=2.5,
            odometry_yaw_bias_rad_s=0.03,
            odometry_yaw_bias_walk_rad_s_sqrt_s=0.005,
            detector=det,
        )
    names = ", ".join((*REGIMES, BIASED_REGIME))
    raise SwarmInputError("regime", f"unknown regime {name!r}", f"use one of {names}")


def regime_dataset(name: str, seed: int) -> SlamDataset:
    """The seeded dataset of regime ``name`` (with ground truth)."""
    return simulate_dataset(regime_config(name), np.random.default_rng(seed))
