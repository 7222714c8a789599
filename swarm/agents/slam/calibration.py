"""Estimating how optimistic a dataset's stated odometry noise is, from the data (no ids, no truth).

Variance component estimation (Förstner 1979; the iterated form of Helmert's): the factor graph holds two
groups of measurements, odometry and landmark observations, each with a stated covariance ``Sigma_g`` that is
right only up to an unknown factor, ``sigma_g^2 Sigma_g``. At the least-squares solution the weighted square
sum of a group's residuals ``Omega_g = sum_i e_i^T W_i e_i`` has the expectation ``sigma_g^2 r_g``, where ``r_g``
is the group's redundancy, ``r_g = n_g - tr(W_g A_g Sigma_x A_g^T)`` (``n_g`` its rows, ``A_g`` its Jacobian,
``Sigma_x`` the covariance of the solution): the share of the group in the ``rows - unknowns`` degrees of
freedom. So ``sigma_g^2 <- sigma_g^2 Omega_g / r_g``, re-weight, re-solve, until the factors settle. Odometry
redundancy comes from the joint marginal of each odometry factor's two poses; the observations' is the rest
of the total ``rows - unknowns`` (the prior on the first pose keeps its stated noise and has its own redundancy,
close to 0; a merged landmark's sightings are factors on the landmark it was merged into).

Without ids the graph itself comes from an association, which depends on the odometry noise (its gates), so
:func:`estimate_odometry_scale` alternates: run iSAM2 with JCBB over a prefix of the data with the current
scale, estimate the variance components on the graph it built, repeat with the new scale
(``SlamConfig.odometry_scale_passes`` times).

One component, not one per odometry axis: on Victoria Park with the ids (first 2000 steps) a factor per axis
sends the x and y factors towards 0 with a redundancy towards 0 (they are not estimable: the translation of a
step is hardly checked by anything else) and puts the heading at 5.1x; and inflating only the heading (5.14x,
translation as stated) made iSAM2 without ids meet an indeterminate system at step 1259.

Measured on Victoria Park (the method does not depend on it; these are what it finds): with the ids, one
odometry component on the first 1000 / 2000 / all steps gives 5.44 / 4.61 / 4.21 (both components: odometry
6.67 / 5.08 / 8.15, not converged on all steps, and observations 0.31 / 0.24 / 0.22: the file's landmark noise is
pessimistic); without ids, 1000 steps, pass 1 4.34, pass 2 5.35 (2000 steps: 3.90, 4.58). On the seeded regimes
(whole runs, seeds 0-2) whose stated noise is the true one it finds 0.82 to 1.01, except long_loop seed 0: 3.73,
where JCBB's association breaks and its errors are read as odometry noise (the estimate cannot tell them apart);
on yaw_biased, whose wandering yaw-rate bias the stated noise leaves out, 1.59 to 3.40.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import gtsam
import numpy as np

from swarm.agents.slam.datasets import SlamDataset
from swarm.agents.slam.models import SlamConfig
from swarm.errors import SwarmInputError


@dataclass(frozen=True)
class VarianceComponents:
    """Result of :func:`variance_components`: the variance factors (multiplying the covariances the graph was
    built with) of the odometry and of the observations, their redundancies and the VCE iterations used."""

    odometry_variance_factor: float
    observation_variance_factor: float
    odometry_redundancy: float
    observation_redundancy: float
    iterations: int


@dataclass(frozen=True)
class OdometryScaleEstimate:
    """Result of :func:`estimate_odometry_scale`.

    Attributes:
        scale: Factor to multiply the stated odometry standard deviations by (``sqrt`` of the variance factor
            relative to the stated covariance).
        steps: Steps of the prefix it was estimated on.
        passes: Per association pass, the scale it ended with.
        components: The last pass's :class:`VarianceComponents`.
    """

    scale: float
    steps: int
    passes: tuple[float, ...]
    components: VarianceComponents


def _scaled_graph(graph: gtsam.NonlinearFactorGraph, v_odo: float, v_obs: float) -> tuple:
    """The graph with every odometry covariance times ``v_odo`` and every observation covariance times
    ``v_obs``; also the odometry factors and the fixed ones (the prior, the fusions of merged landmarks) of the
    new graph."""
    out = gtsam.NonlinearFactorGraph()
    odo, prior, n_obs = [], [], 0
    for i in range(graph.size()):
        f = graph.at(i)
        if f is None:
            continue
        if isinstance(f, gtsam.BetweenFactorPose2):
            cov = np.asarray(f.noiseModel().covariance()) * v_odo
            f = gtsam.BetweenFactorPose2(
                f.keys()[0], f.keys()[1], f.measured(), gtsam.noiseModel.Gaussian.Covariance(cov)
            )
            odo.append(f)
        elif isinstance(f, gtsam.BearingRangeFactor2D):
            m = f.measured()
            sig = np.asarray(f.noiseModel().sigmas()) * np.sqrt(v_obs)
            f = gtsam.BearingRangeFactor2D(
                f.keys()[0], f.keys()[1], m.bearing(), m.range(), gtsam.noiseModel.Diagonal.Sigmas(sig)
            )
            n_obs += 1
        elif isinstance(f, (gtsam.PriorFactorPose2, gtsam.BetweenFactorPoint2)):  # kept as stated
            prior.append(f)
        else:
            raise SwarmInputError(
                "graph", f"variance component estimation does not know a {type(f).__name__}",
                "turn the odometry yaw-bias self-calibration off for the estimate",
            )  # fmt: skip
        out.add(f)
    return out, odo, prior, n_obs


def _redundancy(factors: list, marginals: gtsam.Marginals, values: gtsam.Values) -> float:
    """Sum over ``factors`` of ``rows - tr(A Sigma A^T)`` with the whitened Jacobian ``A`` at ``values``."""
    total = 0.0
    for f in factors:
        keys = list(f.keys())
        A, _ = f.linearize(values).jacobian()
        if len(keys) == 1:
            S = np.asarray(marginals.marginalCovariance(keys[0]))
        else:
            jm = marginals.jointMarginalCovariance(gtsam.KeyVector(keys))
            S = np.block([[np.asarray(jm.at(a, b)) for b in keys] for a in keys])
        total += A.shape[0] - float(np.einsum("ij,jk,ik->", A, S, A))
    return total


def variance_components(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    *,
    max_iterations: int = 20,
    tol: float = 1e-3,
    estimate_observations: bool = True,
) -> tuple[VarianceComponents, gtsam.Values]:
    """Iterated Förstner variance component estimation of the odometry (``BetweenFactorPose2``) and observation
    (``BearingRangeFactor2D``) groups of ``graph``, starting the solution from ``values``; the prior keeps its
    stated covariance; with ``estimate_observations=False`` the observations keep theirs too (one component:
    the odometry's, relative to a sensor noise taken as right). Returns the components and the final
    solution."""
    v_odo = v_obs = 1.0
    r_odo = r_obs = float("nan")
    iterations = 0
    while iterations < max_iterations:
        iterations += 1
        g, odo, prior, n_obs = _scaled_graph(graph, v_odo, v_obs)
        values = gtsam.LevenbergMarquardtOptimizer(g, values).optimize()
        marginals = gtsam.Marginals(g, values)
        rows = sum(f.dim() for f in odo) + 2 * n_obs + sum(f.dim() for f in prior)
        r_total = rows - values.dim()
        r_odo = _redundancy(odo, marginals, values)
        r_obs = r_total - r_odo - _redundancy(prior, marginals, values)
        if r_odo <= 1.0 or r_obs <= 1.0:
            raise SwarmInputError(
                "odometry_scale_steps",
                f"the graph has too little redundancy to estimate the noise (odometry {r_odo:.1f}, "
                f"observations {r_obs:.1f})",
                "use a longer prefix where landmarks are seen more than once, or give the scale "
                "(swarm slam --odometry-sigma-scale; --odometry-scale-steps 0 trusts the stated noise)",
            )
        omega_odo = 2.0 * sum(f.error(values) for f in odo)
        omega_obs = 2.0 * float(g.error(values)) - omega_odo - 2.0 * sum(f.error(values) for f in prior)
        f_odo, f_obs = omega_odo / r_odo, omega_obs / r_obs
        if not estimate_observations:
            f_obs = 1.0
        v_odo, v_obs = v_odo * f_odo, v_obs * f_obs
        if abs(f_odo - 1.0) < tol and abs(f_obs - 1.0) < tol:
            break
    return VarianceComponents(v_odo, v_obs, r_odo, r_obs, iterations), values


#: Steps of the prefix the estimate runs over when the config leaves ``odometry_scale_steps`` at 0.
DEFAULT_ESTIMATE_STEPS = 1000


def estimate_odometry_scale(ds: SlamDataset, config: SlamConfig) -> OdometryScaleEstimate:
    """Estimate by how much ``ds``'s stated odometry standard deviations must be multiplied, from the data alone.

    iSAM2 (smoothing mode) with JCBB (``config``'s association settings; never the ids) runs over the first
    ``config.odometry_scale_steps`` steps (:data:`DEFAULT_ESTIMATE_STEPS` where that is 0, "off" for
    ``swarm slam``) with the odometry noise ``config.odometry_sigma`` times the current
    scale (1 at first); :func:`variance_components` on the graph it built (re-solved by Levenberg-Marquardt)
    gives the odometry's variance factor (one component: the observation noise ``config`` states is taken as
    right, and it fixes the unit), the scale is multiplied by its square root, and this is repeated
    ``config.odometry_scale_passes`` times (the association, hence the graph, depends on the scale: the first
    pass associates with the stated noise, which is what is in doubt). ``config.odometry_sigma`` is taken as
    the stated noise; the ids are never read.
    """
    from swarm.agents.slam.isam2 import Isam2Slam

    n = min(int(config.odometry_scale_steps or DEFAULT_ESTIMATE_STEPS), ds.n_steps)
    if n < 1:
        raise SwarmInputError(
            "dataset", "has no steps to estimate the odometry noise from", "give a longer one"
        )
    pre = ds.prefix(n)
    scans = pre.scans()
    stated = np.asarray(config.odometry_sigma, dtype=float)
    cfg0 = replace(config, association="jcbb", odometry_yaw_bias_walk_rad_s_sqrt_s=0.0)
    scale, passes = 1.0, []
    comp = None
    for _ in range(config.odometry_scale_passes):
        cfg = replace(cfg0, odometry_sigma=tuple(float(v) for v in stated * scale))
        est = Isam2Slam(cfg, pre.initial_pose, track_pose_cov=False)
        for t in range(1, n + 1):
            est.predict(pre.odometry[t - 1], pre.dt)
            idx = scans[t]
            est.update(pre.obs_range[idx], pre.obs_bearing[idx], None)
        est.finalize()
        comp, _ = variance_components(
            est.graph(),
            est.isam.calculateBestEstimate(),
            max_iterations=config.odometry_scale_iterations,
            estimate_observations=False,
        )
        scale *= float(np.sqrt(comp.odometry_variance_factor))
        passes.append(scale)
    assert comp is not None
    return OdometryScaleEstimate(scale, n, tuple(passes), comp)
