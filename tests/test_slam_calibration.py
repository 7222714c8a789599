"""Odometry noise scale from the data (:mod:`swarm.agents.slam.calibration`): variance component estimation on
the graph iSAM2 with JCBB builds without ids recovers how optimistic the stated odometry noise is."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from swarm.agents.slam.calibration import estimate_odometry_scale, variance_components
from swarm.agents.slam.datasets import regime_config, simulate_dataset
from swarm.agents.slam.isam2 import Isam2Slam
from swarm.agents.slam.models import SlamConfig
from swarm.agents.slam.runner import config_for, run_slam
from swarm.errors import SwarmInputError


def _misstated(regime: str, seed: int, true_over_stated: float, steps: int = 400):
    """A seeded regime whose odometry is drawn with ``true_over_stated`` times the noise the dataset states."""
    sim = regime_config(regime)
    sim = replace(
        sim,
        n_steps=steps,
        odometry_sigma=tuple(true_over_stated * np.asarray(sim.odometry_sigma)),
    )
    ds = simulate_dataset(sim, np.random.default_rng(seed))
    return replace(ds, odometry_sigma=ds.odometry_sigma / true_over_stated)


@pytest.mark.parametrize(("regime", "seed"), [("noisy", 0), ("dense", 1), ("cluttered", 2)])
@pytest.mark.parametrize("true_over_stated", [1.0, 2.0])
def test_the_estimated_scale_recovers_a_misstated_odometry_noise(regime, seed, true_over_stated):
    ds = _misstated(regime, seed, true_over_stated)
    cfg = config_for(ds.strip_ids(), "jcbb")
    found = estimate_odometry_scale(ds.strip_ids(), cfg)
    assert found.steps == ds.n_steps
    assert len(found.passes) == cfg.odometry_scale_passes
    assert found.scale == pytest.approx(true_over_stated, rel=0.15)


def test_the_estimate_never_reads_the_ids():
    ds = _misstated("noisy", 3, 2.0)
    cfg = config_for(ds, "jcbb")
    with_ids = estimate_odometry_scale(ds, cfg)
    without = estimate_odometry_scale(ds.strip_ids(), cfg)
    assert with_ids.scale == without.scale


def test_variance_components_with_the_ids_recover_both_groups():
    """Both components at once on the graph with the true ids: odometry drawn 2x its stated noise, observations
    as stated."""
    ds = _misstated("noisy", 4, 2.0, steps=600)
    est = Isam2Slam(config_for(ds, "known"), ds.initial_pose, track_pose_cov=False)
    run_slam(ds, est, use_ids=True)
    comp, _ = variance_components(est.graph(), est.isam.calculateBestEstimate())
    assert np.sqrt(comp.odometry_variance_factor) == pytest.approx(2.0, rel=0.15)
    assert np.sqrt(comp.observation_variance_factor) == pytest.approx(1.0, rel=0.1)
    # the redundancies share the rows - unknowns degrees of freedom, each a real part of them
    assert comp.odometry_redundancy > 10 and comp.observation_redundancy > 10


def test_a_graph_without_redundancy_is_refused_in_one_line():
    ds = _misstated("noisy", 0, 1.0, steps=3)
    with pytest.raises(SwarmInputError, match=r"^odometry_scale_steps: .*too little redundancy") as err:
        estimate_odometry_scale(ds.strip_ids(), config_for(ds, "jcbb", SlamConfig(min_hits=1)))
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("field", "value"),
    [("odometry_scale_steps", -1), ("odometry_scale_passes", 0), ("odometry_scale_iterations", 0)],
)
def test_config_rejects_bad_calibration_values_in_one_line(field, value):
    with pytest.raises(SwarmInputError, match=rf"^{field}: must be >= ") as err:
        SlamConfig(**{field: value})
    assert "\n" not in str(err.value)
