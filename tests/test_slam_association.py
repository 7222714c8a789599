"""SLAM without ids: JCBB with landmark management on dense, noisy and cluttered fields, against the true ids.

The datasets are the project's own seeded regimes (:func:`swarm.agents.slam.datasets.regime_dataset`): dense
(80 landmarks, about 5.5 detections a step), noisy (odometry and range-bearing noise 2-2.5x the defaults) and
cluttered (20 % misses, 1.5 false detections a scan), each two laps of a 10 m loop so the loop closes; the
tests use the first 400 steps (one lap and a quarter). References with the true ids: the EKF given the ids,
and GTSAM's batch Levenberg-Marquardt on the same factors with the ids.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from swarm.agents.slam.association import AssociationLog
from swarm.agents.slam.datasets import regime_dataset, save_dataset
from swarm.agents.slam.ekf import EkfSlam
from swarm.agents.slam.isam2 import batch_with_ids
from swarm.agents.slam.metrics import association_diagnostics, ate
from swarm.agents.slam.models import SlamConfig, observe
from swarm.agents.slam.runner import config_for, make_estimator, run_slam
from swarm.cli import main

STEPS = 400
REGIMES = ("dense", "noisy", "cluttered")


@pytest.fixture(scope="module", params=REGIMES)
def regime(request):
    return request.param, regime_dataset(request.param, 0).prefix(STEPS)


def seen(ds) -> int:
    return len(np.unique(ds.obs_landmark[ds.obs_landmark >= 0]))


def test_regimes_are_what_they_claim():
    dense = regime_dataset("dense", 0)
    assert len(dense.true_landmarks) == 80
    assert 4.5 <= len(dense.obs_step) / dense.n_steps <= 6.5  # about 5 detections a step
    clutter = regime_dataset("cluttered", 0)
    assert 0.2 < np.mean(clutter.obs_landmark < 0) < 0.3  # a quarter of the detections are false
    again = regime_dataset("noisy", 0)
    np.testing.assert_array_equal(again.obs_range, regime_dataset("noisy", 0).obs_range)  # seeded


def test_ekf_jcbb_within_1_25x_of_the_ekf_with_true_ids(regime):
    name, ds = regime
    known = run_slam(ds, EkfSlam(config_for(ds, "known"), ds.initial_pose), use_ids=True)
    res = run_slam(ds, EkfSlam(config_for(ds, "jcbb"), ds.initial_pose))
    ratio = ate(res.poses, ds.true_poses) / ate(known.poses, ds.true_poses)
    assert ratio <= 1.25, f"{name}: EKF JCBB ATE {ratio:.2f}x the EKF with ids"
    assert abs(len(res.landmarks) - seen(ds)) <= 0.1 * seen(ds)
    d = res.diagnostics
    assert d["associated"] + d["unassociated"] + d["new_landmarks"] == d["observations"] == len(ds.obs_step)
    assert d["duplicates"] == 0 and d["mismatched"] <= 0.01 * d["observations"]
    if name == "cluttered":
        assert d["matched_clutter"] <= 0.05 * d["clutter"]  # clutter is left out


def _isam2_jcbb_over_batch_lm(ds):
    """(iSAM2 with JCBB's ATE over GTSAM batch LM's with the true ids, the iSAM2 run)."""
    cfg = config_for(ds, "jcbb")
    lm = batch_with_ids(ds, cfg)
    res = run_slam(ds, make_estimator("isam2", cfg, ds.initial_pose, track_pose_cov=False))
    return ate(res.poses, ds.true_poses) / ate(lm, ds.true_poses), res


def test_isam2_jcbb_within_1_2x_of_batch_lm_with_true_ids(regime):
    name, ds = regime
    ratio, res = _isam2_jcbb_over_batch_lm(ds)
    assert ratio <= 1.2, f"{name}: iSAM2 JCBB ATE {ratio:.2f}x batch LM with ids"
    assert abs(len(res.landmarks) - seen(ds)) <= 0.1 * seen(ds)
    assert res.diagnostics["duplicates"] == 0


def test_tentative_landmark_from_clutter_is_deleted_and_a_real_one_confirmed():
    cfg = SlamConfig(association="jcbb", min_hits=3, tentative_window_steps=5)
    ekf = EkfSlam(cfg, np.zeros(3))
    real = np.array([[8.0, 1.0]])
    for step in range(8):
        ekf.predict(np.zeros(3), 0.1)
        z, _, _ = observe(ekf.pose, real)
        if step == 0:  # one false detection, never seen again
            z = np.vstack([z, [[5.0, -1.0]]])
        ekf.update(z[:, 0], z[:, 1])
    assert ekf.n_landmarks == 1 and ekf.n_deleted == 1
    np.testing.assert_allclose(ekf.landmarks[0], real[0], atol=1e-6)
    assert ekf.confirmed.all()


def test_duplicate_landmarks_never_seen_together_are_merged_and_the_log_follows():
    cfg = SlamConfig(association="jcbb", min_hits=1)
    ekf = EkfSlam(cfg, np.zeros(3), np.diag([0.5, 0.5, 1e-4]) ** 2)
    ekf.predict(np.zeros(3), 0.1)
    ekf.update(np.array([6.0]), np.array([0.0]))  # landmark A
    # A second estimate of the same point, as a drifted pass leaves it: planted directly in the state.
    ekf._add_landmark(np.array([6.0, 0.0]), -1)
    ekf.mu[-2:] += [0.4, 0.3]
    ekf.P[-2:, :] = 0.0
    ekf.P[:, -2:] = 0.0
    ekf.P[-2:, -2:] = 0.3**2 * np.eye(2)  # uncorrelated, 0.3 m: the 0.5 m offset is within its gate
    ekf._hits[-1], ekf._confirmed[-1] = 1, True
    ekf._scans[-1] = {99}
    ekf.predict(np.zeros(3), 0.1)
    out = ekf.update(np.array([6.0]), np.array([0.0]))
    assert ekf.n_landmarks == 1 and ekf.n_merged == 1 and out[0] == 0
    # mutual exclusion: two landmarks seen in the same scan are never merged, however close
    ekf2 = EkfSlam(cfg, np.zeros(3))
    ekf2.predict(np.zeros(3), 0.1)
    ekf2.update(np.array([6.0, 6.0]), np.array([0.0, 0.03]))
    ekf2.predict(np.zeros(3), 0.1)
    ekf2.update(np.array([6.0, 6.0]), np.array([0.0, 0.03]))
    assert ekf2.n_landmarks == 2 and ekf2.n_merged == 0


def test_association_log_resolves_deletions_merges_and_late_attachments():
    log = AssociationLog()
    log.record(np.array([0, 1, -1]), np.array([True, True, False]))
    log.record(np.array([0, 2]), np.array([False, True]))
    log.attach(0, 2, 3, spawned=True)  # a smoother confirmed a tentative seen in scan 0
    log.merge(2, 1)
    rows, spawned = log.resolve([0, 3, 1])  # key 1 -> row 2, key 3 -> row 1; key 2 merged into 1
    np.testing.assert_array_equal(rows[0], [0, 2, 1])
    np.testing.assert_array_equal(rows[1], [0, 2])
    np.testing.assert_array_equal(spawned[0], [True, True, True])
    np.testing.assert_array_equal(spawned[1], [False, False])  # key 2 was merged away: it started nothing
    rows, spawned = log.resolve([0])  # keys 1, 2, 3 deleted
    np.testing.assert_array_equal(rows[0], [0, -1, -1])
    np.testing.assert_array_equal(spawned[0], [True, False, False])


def test_diagnostics_count_clutter_mismatches_and_duplicates():
    truth = np.array([0, 0, 1, 1, -1, -1])
    assoc = np.array([0, 0, 1, 0, 1, -1])  # one sighting of landmark 1 paired with landmark 0, one clutter
    spawned = np.array([True, False, True, False, False, False])
    est = np.array([[0.0, 0.0], [5.0, 0.0], [0.05, 0.0]])  # map row 2: a second estimate of true 0
    covs = np.repeat(0.01 * np.eye(2)[None], 3, axis=0)
    d = association_diagnostics(
        assoc, spawned, est, obs_truth=truth, landmark_covs=covs, true_landmarks=np.array([[0.0, 0], [5, 0]])
    )
    assert (d["associated"], d["unassociated"], d["new_landmarks"]) == (3, 1, 2)
    assert (d["clutter"], d["matched_clutter"], d["mismatched"], d["split_landmarks"]) == (2, 1, 1, 1)
    assert d["duplicates"] == 1 and d["landmarks_seen"] == 2


def test_cli_prints_and_writes_the_diagnostics(tmp_path, capsys):
    ds = regime_dataset("cluttered", 1).prefix(60)
    data = save_dataset(tmp_path / "c.npz", ds)
    out = tmp_path / "est.npz"
    assert main(["slam", str(data), "--association", "jcbb", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "association: observations" in text and "matched clutter" in text and "duplicates" in text
    with np.load(out) as f:
        diag = json.loads(str(f["diagnostics_json"]))
        assert diag["observations"] == len(ds.obs_step) == len(f["spawned"])
        assert diag["new_landmarks"] == int(f["spawned"].sum()) == len(f["landmarks"])


def test_isam2_ekf_mode_on_noisy_data_differs_from_the_ekf_only_by_linearisation_points():
    """The README's statement: on noisy data iSAM2's EKF-equivalent mode is not equal to the EKF (one
    linearisation point per variable, manifold retraction), but stays within millimetres with the default
    prior; on noise-free data the existing test holds them to 1e-6."""
    from swarm.agents.slam.datasets import SimConfig, simulate_dataset
    from swarm.agents.slam.isam2 import Isam2Slam
    from swarm.world.sensors import LandmarkDetectorConfig

    det = LandmarkDetectorConfig(max_range_m=10.0, fov_rad=np.pi, range_sigma_m=0.05, bearing_sigma_rad=0.01)
    sim = SimConfig(n_steps=80, n_landmarks=20, min_separation_m=3.0, detector=det)
    ds = simulate_dataset(sim, np.random.default_rng(1))
    cfg = config_for(ds, "known")
    ekf, isam = EkfSlam(cfg, ds.initial_pose), Isam2Slam(cfg, ds.initial_pose, mode="ekf")
    scans, diffs = ds.scans(), []
    for t in range(1, ds.n_steps + 1):
        for est in (ekf, isam):
            est.predict(ds.odometry[t - 1], ds.dt)
            est.update(ds.obs_range[scans[t]], ds.obs_bearing[scans[t]], ds.obs_landmark[scans[t]])
        diffs.append(np.hypot(*(ekf.pose - isam.pose)[:2]))
    assert 1e-5 < max(diffs) < 0.01  # not equal, and millimetres (7.1 mm measured)


def test_isam2_deferred_commits_build_the_same_solution_with_fewer_updates():
    """``max_deferred_scans``: with known ids several scans enter iSAM2 in one update, with JCBB only the steps
    without detections are queued (Victoria Park's first 400 steps: 44 % have none); the associations are the
    same, the graph is the same and the smoothed trajectory agrees to millimetres (iSAM2 relinearises on its
    own schedule, so the linearisation points differ), with fewer ``ISAM2.update`` calls."""
    from swarm.agents.slam.datasets import victoria_park
    from swarm.agents.slam.isam2 import Isam2Slam

    for ds, association in (
        (regime_dataset("cluttered", 2).prefix(150), "known"),
        (victoria_park().prefix(400), "jcbb"),
    ):
        cfg = config_for(ds, association, SlamConfig(min_hits=1, candidate_radius_m=10.0))
        every = Isam2Slam(cfg, ds.initial_pose, track_pose_cov=False)
        queued = Isam2Slam(cfg, ds.initial_pose, track_pose_cov=False, max_deferred_scans=4)
        use_ids = association == "known"
        a, b = run_slam(ds, every, use_ids=use_ids), run_slam(ds, queued, use_ids=use_ids)
        np.testing.assert_array_equal(a.associations, b.associations)
        assert np.max(np.hypot(*(a.poses - b.poses)[:, :2].T)) < 5e-3
        assert queued.n_updates <= every.n_updates - 0.15 * ds.n_steps
        assert queued.graph().size() == every.graph().size()


def test_long_loop_closes_without_pairing_new_landmarks_with_old_ones():
    """A 250 m loop (``long_loop``, seed 2, whole run): when the loop closes, the pose is uncertain by metres
    and trees never seen before come into view among mapped ones. The EKF with JCBB must close the loop like
    the EKF with the ids (the 'recover an unambiguous pairing' rule, on, paired a new tree with a mapped one
    4.8 m away on seed 1; on this seed the EKF ended 2.8x the EKF with ids with 175 landmarks for 120)."""
    ds = regime_dataset("long_loop", 2)
    known = run_slam(ds, EkfSlam(config_for(ds, "known"), ds.initial_pose), use_ids=True)
    res = run_slam(ds, EkfSlam(config_for(ds, "jcbb"), ds.initial_pose))
    ratio = ate(res.poses, ds.true_poses) / ate(known.poses, ds.true_poses)
    assert ratio <= 1.25, f"long loop: EKF JCBB ATE {ratio:.2f}x the EKF with ids"
    assert abs(len(res.landmarks) - seen(ds)) <= 0.1 * seen(ds)
    assert res.diagnostics["split_landmarks"] <= 2


def test_a_gated_pairing_less_likely_than_an_unmapped_landmark_is_undone():
    """The new-landmark likelihood test: with the pose metres off (a drifted heading), the chi-square gate of a
    mapped tree takes in a detection 3.7 m away; at a density of one tree per 300 m^2 an unmapped tree there is
    more likely, so the pairing is undone; with no landmark around (density 0) nothing is undone. With a
    well-known pose an exact re-observation passes, and the detection 3.7 m off is far outside the gate."""
    from swarm.agents.slam.association import individual_d2, less_likely_than_new

    pose = np.array([0.0, 0.0, 0.0])
    landmark = np.array([[20.0, 0.0]])
    z_hat, Hx, Hl = observe(pose, landmark)
    R = np.diag([0.1**2, 0.01**2])
    other = np.array([[np.hypot(20.0, 3.7), np.arctan2(3.7, 20.0)]])  # a tree 3.7 m from the mapped one
    density = np.array([1.0 / 300.0])
    assign = np.array([0])

    def P_with(pos_sigma_m: float, yaw_sigma_rad: float) -> np.ndarray:
        P = np.zeros((5, 5))
        P[:3, :3] = np.diag([pos_sigma_m**2, pos_sigma_m**2, yaw_sigma_rad**2])
        P[3:, 3:] = np.eye(2) * 0.05**2
        return P

    lost = P_with(10.0, 0.15)
    d2 = individual_d2(other, z_hat, Hx, Hl, lost, R)
    assert d2[0, 0] < 9.21  # inside the 99 % gate
    assert less_likely_than_new(other, Hx, Hl, lost, R, assign, d2, density)[0]
    assert not less_likely_than_new(other, Hx, Hl, lost, R, assign, d2, np.zeros(1))[0]
    assert not less_likely_than_new(other, Hx, Hl, lost, R, np.array([-1]), d2, density)[0]
    known = P_with(0.1, 0.005)
    same = z_hat.copy()
    d2k = individual_d2(same, z_hat, Hx, Hl, known, R)
    assert not less_likely_than_new(same, Hx, Hl, known, R, assign, d2k, density)[0]
    d2o = individual_d2(other, z_hat, Hx, Hl, known, R)
    assert d2o[0, 0] > 18.42  # outside even the 99.99 % gate with a well-known pose


@pytest.mark.parametrize(
    ("name", "seed"), [("cluttered", 1), ("cluttered", 2), ("noisy", 2), ("long_loop", 2)]
)
def test_isam2_jcbb_whole_runs_within_the_aims(name, seed):
    """Whole runs where iSAM2 with JCBB missed the aims (1.2x batch LM with the ids, the landmark count within
    10 % of the landmarks seen): clutter confirmed tentative landmarks (cluttered seed 1: 57 for 50), and the
    99 % gate dropped the true pairings with the largest innovations, the ones that correct the estimate
    (cluttered seed 2: 1.62x, noisy seed 2: 1.21x). Tentative landmarks are now fused and gated like mapped
    ones (``tentative_fusion``), unambiguous pairings up to the 99.99 % gate are recovered, and merges pass a
    likelihood test (``merge_likelihood_test``: without it the recovery fused a new tree with an old one 4.4 m
    away when the long loop closed)."""
    ds = regime_dataset(name, seed)
    ratio, res = _isam2_jcbb_over_batch_lm(ds)
    assert ratio <= 1.2, f"{name} seed {seed}: iSAM2 JCBB ATE {ratio:.2f}x batch LM with ids"
    assert abs(len(res.landmarks) - seen(ds)) <= 0.1 * seen(ds)
    d = res.diagnostics
    assert d["mismatched"] == 0 and d["duplicates"] == 0
    if name == "cluttered":
        assert d["matched_clutter"] <= 0.02 * d["clutter"]


def test_isam2_tentative_landmarks_fused_keep_clutter_out_of_the_map():
    """``tentative_fusion``: a tentative landmark's position fuses its sightings and a detection re-observes it
    within the 99 % gate; with the last sighting and the 99.99 % gate (before), clutter was confirmed as
    landmarks that are never seen again (cluttered seed 1, 400 steps: more clutter paired, more landmarks)."""
    from dataclasses import replace

    ds = regime_dataset("cluttered", 1).prefix(STEPS)
    cfg = config_for(ds, "jcbb")
    runs = {
        fused: run_slam(ds, make_estimator("isam2", replace(cfg, tentative_fusion=fused), ds.initial_pose))
        for fused in (True, False)
    }
    on, off = runs[True].diagnostics, runs[False].diagnostics
    assert on["matched_clutter"] < off["matched_clutter"]
    assert on["landmarks"] < off["landmarks"]
    assert abs(on["landmarks"] - on["landmarks_seen"]) <= 0.05 * on["landmarks_seen"]
