"""SLAM: EKF vs iSAM2, data association (NN, JCBB), consistency (NEES), Victoria Park, datasets and the CLI."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest
from scipy.stats import chi2

from swarm.agents.slam.association import jcbb, joint_d2, nearest_neighbour
from swarm.agents.slam.datasets import (
    SimConfig,
    load_dataset,
    save_dataset,
    simulate_dataset,
    victoria_park,
)
from swarm.agents.slam.ekf import EkfSlam
from swarm.agents.slam.isam2 import Isam2Slam
from swarm.agents.slam.metrics import ate, chi2_band, map_rmse, nees, pose_errors
from swarm.agents.slam.models import SlamConfig, motion, observe
from swarm.agents.slam.runner import config_for, make_estimator, run_slam
from swarm.cli import main
from swarm.errors import SwarmInputError
from swarm.geometry import wrap_angle
from swarm.world.sensors import LandmarkDetectorConfig

#: Prefix of Victoria Park used in the tests (the whole 6968 steps run in benchmarks/slam.py).
VP_TEST_STEPS = 3500


def noise_free(ds):
    """The same dataset with exact odometry and observations (the problem linearised about the truth)."""
    tp, tl = ds.true_poses, ds.true_landmarks
    odo = np.empty_like(ds.odometry)
    for t in range(ds.n_steps):
        # invert the motion model exactly: body-frame displacement / dt
        d = tp[t + 1, :2] - tp[t, :2]
        c, s = np.cos(tp[t, 2]), np.sin(tp[t, 2])
        odo[t] = [(c * d[0] + s * d[1]) / ds.dt, (-s * d[0] + c * d[1]) / ds.dt, 0.0]
        odo[t, 2] = wrap_angle(tp[t + 1, 2] - tp[t, 2]) / ds.dt
    keep = ds.obs_landmark >= 0
    z = np.array(
        [observe(tp[t], tl[j][None])[0][0] for t, j in zip(ds.obs_step[keep], ds.obs_landmark[keep])]
    )
    return replace(
        ds,
        odometry=odo,
        obs_step=ds.obs_step[keep],
        obs_range=z[:, 0],
        obs_bearing=z[:, 1],
        obs_landmark=ds.obs_landmark[keep],
    )


def easy_sim(n_steps=150, **det):
    base = dict(max_range_m=10.0, fov_rad=np.pi, range_sigma_m=0.05, bearing_sigma_rad=0.01)
    base.update(det)
    return SimConfig(
        n_steps=n_steps, n_landmarks=20, min_separation_m=3.0, detector=LandmarkDetectorConfig(**base)
    )


def test_motion_model_is_pose2_compose():
    pose, u, dt = np.array([1.0, -2.0, 3.0]), np.array([0.7, -0.2, 0.4]), 0.5
    new, F, G = motion(pose, u, dt)
    ref = gtsam.Pose2(*pose).compose(gtsam.Pose2(*(u * dt)))
    np.testing.assert_allclose(new, [ref.x(), ref.y(), ref.theta()], atol=1e-12)
    eps = 1e-6  # Jacobians against finite differences
    for k in range(3):
        dp = np.zeros(3)
        dp[k] = eps
        num = (motion(pose + dp, u, dt)[0] - motion(pose - dp, u, dt)[0]) / (2 * eps)
        np.testing.assert_allclose(F[:, k], num, atol=1e-6)
        num = (motion(pose, u + dp, dt)[0] - motion(pose, u - dp, dt)[0]) / (2 * eps)
        np.testing.assert_allclose(G[:, k], num, atol=1e-6)
    assert -np.pi <= new[2] < np.pi


def test_ekf_and_isam2_ekf_mode_agree_on_a_linear_gaussian_problem():
    """With exact data both linearise about the truth: the same Gaussian, to 1e-6 (relative)."""
    ds = noise_free(simulate_dataset(easy_sim(80), np.random.default_rng(3)))
    cfg = config_for(ds, "known")
    P0 = np.diag([0.05, 0.05, 0.01])
    ekf = EkfSlam(cfg, ds.initial_pose, P0)
    isam = Isam2Slam(cfg, ds.initial_pose, P0, mode="ekf")
    r_e = run_slam(ds, ekf, use_ids=True)
    r_i = run_slam(ds, isam, use_ids=True)
    assert ekf.n_landmarks == isam.n_landmarks >= 5
    scale = np.abs(r_e.pose_cov).max()
    np.testing.assert_allclose(r_i.poses, r_e.poses, atol=1e-6)
    np.testing.assert_allclose(r_i.pose_cov, r_e.pose_cov, rtol=1e-6, atol=1e-6 * scale)
    np.testing.assert_allclose(r_i.landmarks, r_e.landmarks, atol=1e-6)
    for j in range(ekf.n_landmarks):
        c = ekf.landmark_cov(j)
        np.testing.assert_allclose(isam.landmark_cov(j), c, rtol=1e-6, atol=1e-6 * np.abs(c).max())
    # the covariances are not trivial: the pose uncertainty grew from P0 and the map shrank it again
    assert not np.allclose(r_e.pose_cov[-1], P0, rtol=0.1)


def planted_ambiguity():
    """Three landmarks in a column ahead, a robot uncertain sideways, two detections of the lower two shifted
    by the robot's true sideways offset (0.9 m). Individually each detection is closer to the wrong landmark;
    jointly only the true pairing fits one common offset."""
    pose = np.array([0.0, 0.0, 0.0])
    lms = np.array([[10.0, 0.0], [10.0, 1.5], [10.0, 3.5]])
    shift = 0.9
    P = np.zeros((9, 9))
    P[:3, :3] = np.diag([0.01, 1.0, 1e-6])  # 1 m sideways
    for k in range(3):
        P[3 + 2 * k : 5 + 2 * k, 3 + 2 * k : 5 + 2 * k] = 1e-6 * np.eye(2)
    R = np.diag([0.02**2, 0.003**2])
    true_pts = lms[:2] + [0.0, shift]  # what the robot sees of landmarks 0 and 1
    z, _, _ = observe(pose, true_pts)
    z_hat, Hx, Hl = observe(pose, lms)
    return z, z_hat, Hx, Hl, P, R


def test_jcbb_rejects_the_planted_ambiguous_association_that_nn_accepts():
    z, z_hat, Hx, Hl, P, R = planted_ambiguity()
    nn = nearest_neighbour(z, z_hat, Hx, Hl, P, R, gate_prob=0.99)
    jc = jcbb(z, z_hat, Hx, Hl, P, R, gate_prob=0.99)
    np.testing.assert_array_equal(nn.assignment, [1, 2])  # individually nearest, jointly wrong
    np.testing.assert_array_equal(jc.assignment, [0, 1])  # the truth
    nn_pairs = list(enumerate(nn.assignment))
    assert joint_d2(nn_pairs, z, z_hat, Hx, Hl, P, R) > chi2.ppf(0.99, 4)  # NN's hypothesis is incompatible
    assert joint_d2([(0, 0), (1, 1)], z, z_hat, Hx, Hl, P, R) < chi2.ppf(0.99, 4)


def test_jcbb_leaves_clutter_unpaired_and_flags_new_landmarks():
    z, z_hat, Hx, Hl, P, R = planted_ambiguity()
    z = np.vstack([z, [[10.0, -1.2]]])  # far from every landmark: unexplained
    jc = jcbb(z, z_hat, Hx, Hl, P, R, gate_prob=0.99)
    np.testing.assert_array_equal(jc.assignment, [0, 1, -1])
    np.testing.assert_array_equal(jc.unexplained, [False, False, True])


@pytest.mark.parametrize("method", ["ekf", "isam2"])
@pytest.mark.parametrize("association", ["nn", "jcbb"])
def test_nn_and_jcbb_recover_the_known_association_map(method, association):
    ds = simulate_dataset(easy_sim(150), np.random.default_rng(21))
    base = SlamConfig(min_hits=1)
    known = run_slam(ds, make_estimator(method, config_for(ds, "known", base), ds.initial_pose), use_ids=True)
    est = make_estimator(method, config_for(ds, association, base), ds.initial_pose)
    res = run_slam(ds, est)
    assert len(res.landmarks) == len(known.landmarks)
    # nearly every observation paired (the 1 % beyond the 99 % gate are dropped), each map entry with exactly
    # one true landmark
    assert np.mean(res.associations >= 0) > 0.97
    for j in range(len(res.landmarks)):
        assert len(set(ds.obs_landmark[res.associations == j])) == 1
    # the same map as with known ids, to well within the landmark uncertainty
    assert map_rmse(res.landmarks, known.landmarks) < 0.02
    seen = ds.true_landmarks[np.unique(ds.obs_landmark[ds.obs_landmark >= 0])]
    assert map_rmse(res.landmarks, seen) < 0.3  # sanity: absolute drift of a 15 s run


@pytest.mark.parametrize("association", ["nn", "jcbb"])
def test_clutter_and_misses_do_not_corrupt_the_map(association):
    ds = simulate_dataset(easy_sim(300, miss_prob=0.1, clutter_rate=0.5), np.random.default_rng(5))
    est = make_estimator("ekf", config_for(ds, association), ds.initial_pose)
    res = run_slam(ds, est)
    assert abs(len(res.landmarks) - len(ds.true_landmarks)) <= 2
    clutter = ds.obs_landmark < 0
    assert np.mean(res.associations[clutter] >= 0) < 0.1  # clutter is mostly left out
    assert ate(res.poses, ds.true_poses) < 0.3


def test_ekf_is_consistent_mean_nees_in_95_band_over_50_runs():
    sim = easy_sim(100, range_sigma_m=0.1, bearing_sigma_rad=0.02)
    runs = []
    for seed in range(50):
        ds = simulate_dataset(sim, np.random.default_rng(seed))
        res = run_slam(ds, EkfSlam(config_for(ds, "known"), ds.initial_pose), use_ids=True)
        runs.append(nees(pose_errors(res.poses, ds.true_poses)[1:], res.pose_cov[1:]))
    mean_nees = np.mean(runs, axis=0)  # per step, over the 50 runs
    lo, hi = chi2_band(3, 50)
    # The mean NEES over runs and steps lies in the 95 % band of a 50-run average of chi-square(3) ...
    assert lo <= mean_nees.mean() <= hi
    # ... and so does the per-step 50-run average at most steps (steps are correlated, so not at 95 % of them).
    assert np.mean((mean_nees >= lo) & (mean_nees <= hi)) >= 0.8


@pytest.fixture(scope="module")
def vp_prefix():
    return victoria_park().prefix(VP_TEST_STEPS)


def test_victoria_park_loader(vp_prefix):
    full = victoria_park()
    assert full.n_steps == 6968 and len(full.obs_step) == 3640
    assert len(set(full.obs_landmark)) == 151
    np.testing.assert_allclose(full.odometry_sigma, [0.01, 0.002, 0.002])
    assert np.all(victoria_park(strip_ids=True).obs_landmark == -1)
    assert 4.0 < full.obs_range.min() and full.obs_range.max() < 25.0


def test_victoria_park_isam2_matches_batch_levenberg_marquardt(vp_prefix):
    ds = vp_prefix
    est = Isam2Slam(config_for(ds, "known"), ds.initial_pose, track_pose_cov=False)
    res = run_slam(ds, est, use_ids=True)
    # one ISAM2.update per step, the prior's, and relinearize_skip (10) settling updates at the end of the run
    assert est.n_updates == ds.n_steps + 1 + 10
    batch = gtsam.LevenbergMarquardtOptimizer(est.graph(), est.initial).optimize()
    poses = gtsam.utilities.extractPose2(batch)
    rms = np.sqrt(np.mean(np.sum((poses[:, :2] - res.poses[:, :2]) ** 2, axis=1)))
    # 2.7 mm measured, with the settling updates (the first 2000 steps end unconverged without them)
    assert rms < 0.02
    assert len(res.landmarks) == len(set(ds.obs_landmark))


def test_victoria_park_jcbb_without_ids_finds_the_landmark_count(vp_prefix):
    ds = vp_prefix.strip_ids()
    truth = len(set(vp_prefix.obs_landmark))
    from swarm.commands.slam import victoria_park_unknown_odometry_scale

    scale = victoria_park_unknown_odometry_scale("ekf")
    from swarm.commands.slam import VICTORIA_PARK_UNKNOWN_SETTINGS as settings

    ds = replace(ds, odometry_sigma=ds.odometry_sigma * scale)
    cfg = config_for(ds, "jcbb", SlamConfig(**settings))
    res = run_slam(ds, EkfSlam(cfg, ds.initial_pose))
    assert abs(len(res.landmarks) - truth) <= 0.1 * truth


def test_dataset_round_trip_and_validation(tmp_path):
    ds = simulate_dataset(easy_sim(20), np.random.default_rng(0))
    path = save_dataset(tmp_path / "d.npz", ds)
    back = load_dataset(path)
    np.testing.assert_array_equal(back.odometry, ds.odometry)
    np.testing.assert_array_equal(back.obs_landmark, ds.obs_landmark)
    np.testing.assert_array_equal(back.true_poses, ds.true_poses)
    bad = dict(np.load(path))
    bad["obs_step"] = bad["obs_step"] + 1000
    np.savez(tmp_path / "bad.npz", **bad)
    with pytest.raises(SwarmInputError, match=r"bad.npz:obs_step: must lie in 1\.\.20"):
        load_dataset(tmp_path / "bad.npz")
    del bad["dt"]
    np.savez(tmp_path / "missing.npz", **bad)
    with pytest.raises(SwarmInputError, match="missing key"):
        load_dataset(tmp_path / "missing.npz")


def test_cli_writes_estimates_and_rejects_bad_input(tmp_path, capsys):
    ds = simulate_dataset(easy_sim(40), np.random.default_rng(1))
    data = save_dataset(tmp_path / "d.npz", ds)
    out = tmp_path / "est.npz"
    assert main(["slam", str(data), "--method", "isam2", "--association", "jcbb", "--out", str(out)]) == 0
    with np.load(out) as f:
        assert f["poses"].shape == (41, 3)
        assert f["pose_cov"].shape == (41, 3, 3)
        assert f["landmarks"].ndim == 2 and f["landmarks"].shape[1] == 2
        assert ate(f["poses"], ds.true_poses) < 0.3
    assert "ATE" in capsys.readouterr().out
    bad_out = tmp_path / "never.npz"
    assert main(["slam", str(tmp_path / "nope.npz"), "--out", str(bad_out)]) == 2
    assert "DATA: no such file" in capsys.readouterr().err
    assert (
        main(["slam", "--victoria-park", "--strip-ids", "--association", "known", "--out", str(bad_out)]) == 2
    )
    assert "--association" in capsys.readouterr().err
    assert not bad_out.exists()


def test_config_rejects_bad_values():
    with pytest.raises(SwarmInputError, match="association"):
        SlamConfig(association="magic")
    with pytest.raises(SwarmInputError, match="odometry_sigma"):
        SlamConfig(odometry_sigma=(0.1, 0.0, 0.1))
