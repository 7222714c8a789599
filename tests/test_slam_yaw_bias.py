"""Odometry self-calibration: a yaw-rate bias as a state of iSAM2's graph, on the project's seeded
``yaw_biased`` regime (:func:`swarm.agents.slam.datasets.regime_config`: the odometry's yaw rate carries a bias
of 0.03 rad/s, 1.5x its white sigma, wandering at 0.005 rad/s per sqrt(s); the estimators are told only of the
white noise). Without the calibration JCBB loses this run (seed 0: 85 landmarks for 40, 20x the ATE of batch LM
with the ids, measured with ``benchmarks/slam.py``'s regime code); with it JCBB must hold the issue's ratios."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from swarm.agents.slam.datasets import BIASED_REGIME, regime_dataset
from swarm.agents.slam.isam2 import batch_with_ids
from swarm.agents.slam.metrics import ate
from swarm.agents.slam.models import SlamConfig
from swarm.agents.slam.runner import config_for, make_estimator, run_slam
from swarm.errors import SwarmInputError

CALIBRATION = {"odometry_yaw_bias_walk_rad_s_sqrt_s": 0.005}


@pytest.fixture(scope="module")
def biased():
    return regime_dataset(BIASED_REGIME, 0)


def test_biased_regime_has_the_bias_it_claims(biased):
    bias = biased.extra["odometry_yaw_bias_rad_s"]
    assert len(bias) == biased.n_steps and abs(bias[0] - 0.03) < 0.005
    err = biased.odometry[:, 2] - 0.2  # the true turn rate is 0.2 rad/s
    np.testing.assert_allclose(np.mean(err - bias), 0.0, atol=3 * 0.02 / np.sqrt(biased.n_steps))
    np.testing.assert_array_equal(regime_dataset(BIASED_REGIME, 0).odometry, biased.odometry)  # seeded


def test_isam2_jcbb_with_calibration_within_1_2x_of_batch_lm_with_ids(biased):
    ds = biased
    seen = len(np.unique(ds.obs_landmark[ds.obs_landmark >= 0]))
    cfg = replace(config_for(ds, "jcbb"), **CALIBRATION)
    est = make_estimator("isam2", cfg, ds.initial_pose, track_pose_cov=False)
    res = run_slam(ds, est)
    lm = batch_with_ids(ds, config_for(ds, "known"))
    ratio = ate(res.poses, ds.true_poses) / ate(lm, ds.true_poses)
    assert ratio <= 1.2, f"ATE {ratio:.2f}x batch LM with ids"
    assert abs(len(res.landmarks) - seen) <= 0.1 * seen
    assert res.diagnostics["duplicates"] == 0
    # The smoothed bias follows the true one (its white part alone would be 0.02 rad/s a step).
    b = est.yaw_bias()
    truth = ds.extra["odometry_yaw_bias_rad_s"]
    assert b.shape == truth.shape
    assert np.sqrt(np.mean((b - truth) ** 2)) < 0.2 * np.sqrt(np.mean(truth**2))


def test_calibration_off_by_default_and_checked():
    assert SlamConfig().odometry_yaw_bias_walk_rad_s_sqrt_s == 0.0
    with pytest.raises(SwarmInputError, match="odometry_yaw_bias_walk_rad_s_sqrt_s"):
        SlamConfig(odometry_yaw_bias_walk_rad_s_sqrt_s=-1.0)
    with pytest.raises(SwarmInputError, match="odometry_yaw_bias_segment_steps"):
        SlamConfig(odometry_yaw_bias_segment_steps=0)
