"""Planar SLAM models shared by every estimator: odometry motion, range-bearing observation, configuration.

State convention: a pose is ``[x, y, yaw]`` (m, m, rad) in the world frame; a landmark is ``[x, y]`` (m).
Odometry is the body-frame ``[vx, vy, yaw_rate]`` (m/s, m/s, rad/s) held over a step ``dt`` (s), integrated as
the composition ``pose ⊕ (vx dt, vy dt, yaw_rate dt)`` (exactly GTSAM's ``Pose2.compose``). An observation is
``[range, bearing]`` (m, rad) with the bearing in the body frame, counter-clockwise. Every angle is wrapped to
``[-pi, pi)``. Covariances are in world-frame additive coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from swarm.errors import SwarmInputError
from swarm.geometry import wrap_angle

Association = Literal["known", "nn", "jcbb"]
ASSOCIATIONS: tuple[str, ...] = ("known", "nn", "jcbb")


def rot2(yaw: float) -> np.ndarray:
    """The 2x2 rotation matrix of ``yaw``."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def motion(pose: np.ndarray, odometry: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Propagate ``pose`` by body-frame odometry over ``dt``.

    Returns:
        ``(new_pose, F, G)``: the new pose, the Jacobian with respect to the pose (3x3) and with respect to
        the odometry vector ``[vx, vy, yaw_rate]`` (3x3).
    """
    x, y, yaw = pose
    vx, vy, w = odometry
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = vx * dt, vy * dt
    new = np.array([x + c * dx - s * dy, y + s * dx + c * dy, wrap_angle(yaw + w * dt)])
    F = np.array([[1.0, 0.0, -s * dx - c * dy], [0.0, 1.0, c * dx - s * dy], [0.0, 0.0, 1.0]])
    G = dt * np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return new, F, G


def observe(pose: np.ndarray, landmarks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predicted range-bearing of landmarks ``(n, 2)`` from ``pose``.

    Returns:
        ``(z_hat (n,2), Hx (n,2,3), Hl (n,2,2))``: the prediction and its Jacobians with respect to the pose
        and to the landmark.
    """
    lm = np.atleast_2d(np.asarray(landmarks, dtype=float))
    d = lm - pose[:2]
    q = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
    r = np.sqrt(q)
    z = np.stack([r, wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - pose[2])], axis=1)
    dx, dy = d[:, 0], d[:, 1]
    zero = np.zeros_like(r)
    Hx = np.stack(
        [np.stack([-dx / r, -dy / r, zero], axis=1), np.stack([dy / q, -dx / q, zero - 1.0], axis=1)], axis=1
    )
    Hl = np.stack([np.stack([dx / r, dy / r], axis=1), np.stack([-dy / q, dx / q], axis=1)], axis=1)
    return z, Hx, Hl


def inverse_observe(pose: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World position of detections ``z`` ``(m, 2)`` seen from ``pose``.

    Returns:
        ``(points (m,2), Gx (m,2,3), Gz (m,2,2))``: the points and their Jacobians with respect to the pose
        and to the measurement.
    """
    z = np.atleast_2d(np.asarray(z, dtype=float))
    r, b = z[:, 0], z[:, 1]
    a = pose[2] + b
    c, s = np.cos(a), np.sin(a)
    pts = np.stack([pose[0] + r * c, pose[1] + r * s], axis=1)
    one, zero = np.ones_like(r), np.zeros_like(r)
    Gx = np.stack([np.stack([one, zero, -r * s], axis=1), np.stack([zero, one, r * c], axis=1)], axis=1)
    Gz = np.stack([np.stack([c, -r * s], axis=1), np.stack([s, r * c], axis=1)], axis=1)
    return pts, Gx, Gz


@dataclass(frozen=True)
class SlamConfig:
    """Noise models and data-association settings shared by the EKF and iSAM2 estimators.

    Attributes:
        odometry_sigma: Standard deviations of the measured ``[vx, vy, yaw_rate]`` (m/s, m/s, rad/s).
        range_sigma_m: Range noise (m).
        bearing_sigma_rad: Bearing noise (rad).
        association: ``"known"`` (ids given), ``"nn"`` or ``"jcbb"``.
        gate_prob: Chi-square probability of the individual/joint compatibility gates.
        new_landmark_prob: A detection starts a landmark only if its Mahalanobis distance to every landmark
            exceeds this chi-square quantile (2 dof): no landmark explains it.
        min_hits: A new landmark is kept only once seen this many times (tentative rule against clutter);
            1 disables the rule. With ``"nn"`` the sightings wait outside the map and the confirming one
            initialises the landmark. With ``"jcbb"`` no sighting is lost: the EKF puts a tentative landmark in
            the state at once (it is associated like any other) and deletes it, marginalising it out, if it is
            not confirmed in time; iSAM2 buffers the sightings and, on confirmation, adds every one of them as a
            factor on the pose it was seen from.
        tentative_window_steps: A tentative landmark not confirmed within this many steps is dropped.
        tentative_radius_m: ``"nn"`` only: distance within which a detection re-observes a tentative landmark
            (``"jcbb"`` gates tentative landmarks by Mahalanobis distance like mapped ones).
        candidate_radius_m: Only landmarks within this distance of a detection's projected position are
            considered for association (a cheap pre-filter; the gates decide).
        initial_pose_sigma: Standard deviations of the initial pose ``[x, y, yaw]``.
        merge_duplicates: ``"jcbb"`` only: re-association. After each scan, two landmarks whose difference
            passes the ``gate_prob`` chi-square gate (2 dof, with their joint covariance) and that were never
            seen in one scan (mutual exclusion: one scan sees distinct landmarks) are fused into one, the
            duplicate a drifted estimate leaves when a loop closes.
        recover_unambiguous: ``"jcbb"`` only: after the search, a detection left out by the ``gate_prob`` gate
            whose only candidate within the ``new_landmark_prob`` gate is a landmark no other detection took is
            paired with it if the hypothesis stays jointly compatible at ``new_landmark_prob`` (the 1 % of true
            pairings a 99 % gate rejects are not lost: they are the largest innovations, the ones that correct
            the estimate, and on the ``cluttered`` regime, seed 2, restoring a single one rejected at step 5
            takes iSAM2 from 1.52x batch LM with the ids to 1.07x). ``None`` (the default): on in iSAM2, off in
            the EKF. In iSAM2 a recovered pairing still passes ``new_landmark_likelihood_test`` and the merges
            ``merge_likelihood_test``; in the EKF, without them, "only candidate" says nothing against the other
            reading, a landmark not mapped yet: when a loop closes with a pose uncertainty of metres the wide gate
            around an old landmark takes in new ones (on the ``long_loop`` regime, seed 1, a tree never seen
            before was paired with a mapped one 4.8 m away, and the map split 72 landmarks).
        odometry_yaw_bias_walk_rad_s_sqrt_s: iSAM2 (smoothing mode) only: online self-calibration of a
            yaw-rate bias in the odometry (a heading error that is not white: a steering offset, a tyre radius),
            modelled as a random walk of this intensity (rad/s per sqrt(s)); 0 turns it off. The bias is a
            state of the factor graph, one value per ``odometry_yaw_bias_segment_steps`` steps: each step's
            heading increment is ``(yaw_rate - b) dt``, ``b`` the error of the measured rate (built-in GTSAM
            factors only; see ``Isam2Slam._add_biased_odometry``), and iSAM2 then factorises by QR. Off by
            default: on the ``yaw_biased`` regime (a 0.03 rad/s bias wandering at 0.005 rad/s/sqrt(s)) it takes
            JCBB from 20x batch LM with the ids to 0.2x, but on Victoria Park without ids, where association
            errors feed the bias, it made the whole run worse (309 landmarks for 151, against 193 without).
        odometry_yaw_bias_segment_steps: Steps that share one bias value.
        odometry_yaw_bias_sigma_rad_s: Prior standard deviation of the bias at step 0 (rad/s).
        loop_closure_min_matches: iSAM2 (smoothing mode) with ``"jcbb"`` only: geometric loop closure (0 turns it
            off; the EKF has none). When a
            drift has put revisited landmarks outside every gate they start again as new ones; their
            constellation keeps its shape. Whenever a scan starts a landmark, the landmarks started within the
            last ``loop_closure_window_steps`` steps are matched against the older ones nearby by a rigid 2-D
            motion (:func:`~swarm.agents.slam.association.match_constellation`: RANSAC over landmark pairs,
            enumerated, least-squares re-fit), searched within ``loop_closure_sigmas`` times the newest pose's
            marginal standard deviations (heading, and position plus heading times the distance to the young
            landmarks); an unambiguous motion that lays at least this many young landmarks within
            ``loop_closure_tolerance_m`` of old ones (never seen in one scan with them), and whose expected
            number of false alarms (old landmarks scattered at random at their density within
            ``candidate_radius_m``) is at most ``loop_closure_false_alarms``, fuses each pair, as
            ``merge_duplicates`` does, and the smoother closes the loop (relinearising at once).
        loop_closure_window_steps: Landmarks started within this many steps count as young.
        loop_closure_sigmas: Width of the motion search in standard deviations of the pose marginal. Wide on
            purpose: when the track is lost the marginal is overconfident (on Victoria Park the heading was 8
            sigma off when the closure was needed; 7 missed it there, 10 and 15 found it), and the false-alarm
            test counts every motion tried, so a wider search needs a stronger match.
        loop_closure_tolerance_m: Largest distance of a matched pair after the alignment (m).
        loop_closure_false_alarms: Largest accepted expected number of false alarms (NFA) of a match.
        loop_closure_recheck: After a loop closure, re-associate what the drift paired wrongly
            (:meth:`~swarm.agents.slam.isam2.Isam2Slam._recheck_after_closure`): at the closed estimate, the
            landmark whose sightings lie furthest outside the ``new_landmark_prob`` gate is split, the sightings of
            its latest visit (after a gap of more than ``loop_closure_window_steps``) moved onto a new landmark,
            and the smoother relinearises, until every sighting is consistent; the landmarks split then pass the
            duplicate merge. On ``long_loop`` seed 0 the pose was 3 m off (1.3 m sigma) when the loop closed:
            two trees seen for the first time had been paired with the neighbours mapped at the start; the
            closure laid the loop back but kept those pairings (5.9x batch LM with the ids); with the recheck,
            2 splits and 2 merges, 0.92x.
        odometry_scale_steps: Without ids, estimate the odometry noise a dataset states rather than trust it
            (:func:`~swarm.agents.slam.calibration.estimate_odometry_scale`: variance component estimation on the
            graph iSAM2 with JCBB builds over this many first steps; ``swarm slam`` applies it unless a scale is
            given). 0 (the default) trusts the stated noise: the estimate cannot tell association errors from
            odometry noise (long_loop seed 0 read 3.7 where the truth is 1, while JCBB failed there), and on Victoria Park the x5.35 it
            finds (4.2-5.4 on the graph with the ids) loses the track without ids.
        new_landmark_likelihood_test: iSAM2 with ``"nn"``/``"jcbb"``: a pairing the gates accept is undone, and
            its detection may start a landmark, when its likelihood ``N(nu; 0, S)`` is below the density of a
            landmark not in the map at that spot (the map's own density within ``candidate_radius_m`` of the
            detection, times its range: :func:`~swarm.agents.slam.association.less_likely_than_new`; the
            new-feature test of FastSLAM's maximum-likelihood association). The chi-square gates widen with the
            pose uncertainty and, once the heading has drifted, pair an unmapped tree with a mapped one metres
            away (Victoria Park at x3: every wrong pairing around the lost track at step 4908 had exactly one
            landmark in its gate, the right one outside every gate).
        tentative_fusion: iSAM2 with ``"jcbb"`` (``min_hits`` > 1): a tentative landmark's position is the
            Kalman fusion of its sightings (each projected from the pose it was seen from, the odometry noise
            since the last one added), and a detection re-observes it within the ``gate_prob`` gate, as the
            EKF's tentative landmarks, in its state, are associated. False: the last sighting's position and the
            ``new_landmark_prob`` gate (before): on the ``cluttered`` regime (seeds 0/1/2) clutter then confirmed
            4-7 landmarks (54/57/54 for 50, against 50/51/51), and a clutter detection near a tree being
            started entered its tentative, its sighting a factor for good.
        merge_likelihood_test: iSAM2 ``merge_duplicates``: two landmarks within the gate are fused only if the
            likelihood ``N(l_a - l_b; 0, S)`` of one landmark exceeds the density of distinct ones at that spot
            (the map's own within ``candidate_radius_m`` of ``l_a``), the test ``new_landmark_likelihood_test``
            makes of a pairing. A chi-square gate widens with ``S``: when a loop closes with the pose uncertain
            by metres, a tree just started lies within the gate of an old one 4.4 m away (``long_loop`` seed 2,
            step 609, with recovery on: fused, 70x batch LM with the ids; with this test, 1.03x).
        odometry_scale_passes: Association passes of the estimate (each re-runs the prefix with the last scale).
        odometry_scale_iterations: Largest number of variance component iterations per pass.
    """

    odometry_sigma: tuple[float, float, float] = (0.05, 0.05, 0.02)
    range_sigma_m: float = 0.1
    bearing_sigma_rad: float = 0.02
    association: Association = "known"
    gate_prob: float = 0.99
    new_landmark_prob: float = 0.9999
    min_hits: int = 3
    tentative_window_steps: int = 10
    tentative_radius_m: float = 1.0
    candidate_radius_m: float = 5.0
    initial_pose_sigma: tuple[float, float, float] = (1e-3, 1e-3, 1e-4)
    merge_duplicates: bool = True
    recover_unambiguous: bool | None = None
    odometry_yaw_bias_walk_rad_s_sqrt_s: float = 0.0
    odometry_yaw_bias_segment_steps: int = 10
    odometry_yaw_bias_sigma_rad_s: float = 0.01
    loop_closure_min_matches: int = 3
    loop_closure_window_steps: int = 100
    loop_closure_sigmas: float = 10.0
    loop_closure_tolerance_m: float = 1.5
    loop_closure_false_alarms: float = 0.03
    loop_closure_recheck: bool = True
    odometry_scale_steps: int = 0
    new_landmark_likelihood_test: bool = True
    tentative_fusion: bool = True
    merge_likelihood_test: bool = True
    odometry_scale_passes: int = 2
    odometry_scale_iterations: int = 20

    def __post_init__(self) -> None:
        if self.association not in ASSOCIATIONS:
            raise SwarmInputError(
                "association", f"unknown method {self.association!r}", f"use one of {', '.join(ASSOCIATIONS)}"
            )
        sig = np.asarray(self.odometry_sigma, dtype=float)
        if sig.shape != (3,) or not np.all(sig > 0) or not np.all(np.isfinite(sig)):
            raise SwarmInputError("odometry_sigma", f"must be 3 positive numbers, got {self.odometry_sigma}")
        for name in ("range_sigma_m", "bearing_sigma_rad"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise SwarmInputError(name, f"must be a positive number, got {v}")
        if not 0.0 < self.gate_prob < 1.0 or not self.gate_prob <= self.new_landmark_prob < 1.0:
            raise SwarmInputError(
                "gate_prob", "need 0 < gate_prob <= new_landmark_prob < 1", "e.g. 0.99 and 0.9999"
            )
        if self.min_hits < 1:
            raise SwarmInputError("min_hits", f"must be >= 1, got {self.min_hits}")
        for name in ("odometry_yaw_bias_walk_rad_s_sqrt_s", "odometry_yaw_bias_sigma_rad_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise SwarmInputError(name, f"must be a non-negative number, got {v}", "0 turns it off")
        if self.loop_closure_min_matches < 0 or self.loop_closure_min_matches == 1:
            raise SwarmInputError(
                "loop_closure_min_matches",
                f"must be 0 (off) or >= 2, got {self.loop_closure_min_matches}",
                "a rigid motion needs two pairs",
            )
        for name in (
            "loop_closure_window_steps",
            "loop_closure_sigmas",
            "loop_closure_tolerance_m",
            "loop_closure_false_alarms",
        ):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise SwarmInputError(name, f"must be a positive number, got {v}")
        if self.odometry_scale_steps < 0:
            raise SwarmInputError(
                "odometry_scale_steps",
                f"must be >= 0, got {self.odometry_scale_steps}",
                "0 turns the estimate off",
            )
        for name in ("odometry_scale_passes", "odometry_scale_iterations"):
            if getattr(self, name) < 1:
                raise SwarmInputError(name, f"must be >= 1, got {getattr(self, name)}")
        if self.odometry_yaw_bias_segment_steps < 1:
            raise SwarmInputError(
                "odometry_yaw_bias_segment_steps", f"must be >= 1, got {self.odometry_yaw_bias_segment_steps}"
            )

    @property
    def R(self) -> np.ndarray:
        """Measurement covariance of ``[range, bearing]``."""
        return np.diag([self.range_sigma_m**2, self.bearing_sigma_rad**2])

    @property
    def Q(self) -> np.ndarray:
        """Covariance of the odometry vector."""
        return np.diag(np.square(self.odometry_sigma))

    @property
    def P0(self) -> np.ndarray:
        """Initial pose covariance."""
        return np.diag(np.square(self.initial_pose_sigma))


class SlamEstimator(Protocol):
    """What the env and the CLI need from a planar SLAM estimator (EKF or iSAM2)."""

    def predict(self, odometry: np.ndarray, dt: float) -> None:
        """Move by body-frame odometry ``[vx, vy, yaw_rate]`` held for ``dt`` seconds."""

    def update(self, ranges: np.ndarray, bearings: np.ndarray, ids: np.ndarray | None = None) -> np.ndarray:
        """Fuse detections; return, per detection, the map index it was associated with (-1: none)."""

    @property
    def pose(self) -> np.ndarray:
        """Current pose estimate ``[x, y, yaw]``."""

    @property
    def pose_cov(self) -> np.ndarray:
        """Current pose covariance (3x3, world frame)."""

    @property
    def landmarks(self) -> np.ndarray:
        """Map ``(M, 2)``."""

    def trajectory(self) -> np.ndarray:
        """Best estimate of every pose so far ``(k+1, 3)`` (filtered for the EKF, smoothed for iSAM2)."""
