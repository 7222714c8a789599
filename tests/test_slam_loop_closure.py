"""Geometric loop closure (``SlamConfig.loop_closure_min_matches``): the constellation of recently started
landmarks laid onto the older map by a rigid motion (:func:`swarm.agents.slam.association.match_constellation`,
RANSAC over landmark pairs with an a-contrario false-alarm test), then fused in iSAM2's graph."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.agents.slam.association import match_constellation
from swarm.agents.slam.models import SlamConfig
from swarm.errors import SwarmInputError


def _rot(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def _scene(seed: int, n_old: int = 40, n_revisited: int = 6, n_new: int = 3, noise_m: float = 0.2):
    """Old landmarks scattered over 60 m x 60 m; the young set holds ``n_revisited`` of them seen again through
    a drifted frame (0.35 rad and (6, -4) m off) plus ``n_new`` landmarks never seen before."""
    rng = np.random.default_rng(seed)
    old = rng.uniform(0.0, 60.0, (n_old, 2))
    idx = rng.choice(n_old, n_revisited, replace=False)
    centre = old[idx].mean(axis=0) if n_revisited else np.zeros(2)
    seen = (old[idx] - centre) @ _rot(0.35).T + centre + np.array([6.0, -4.0])
    young = np.vstack([seen + rng.normal(0.0, noise_m, seen.shape), rng.uniform(0.0, 60.0, (n_new, 2))])
    return young, old, idx


@pytest.mark.parametrize("seed", range(5))
def test_a_drifted_constellation_is_laid_back_onto_the_landmarks_it_revisits(seed):
    young, old, idx = _scene(seed)
    allowed = np.ones((len(young), len(old)), dtype=bool)
    m = match_constellation(
        young, old, allowed, tol_m=1.0, max_rotation_rad=0.6, max_shift_m=20.0, min_matches=3
    )
    # Every revisited landmark is paired with the one it is, and nothing else is paired.
    assert {tuple(p) for p in m.pairs} == {(k, int(j)) for k, j in enumerate(idx)}
    assert m.rotation_rad == pytest.approx(-0.35, abs=0.05)
    assert m.rms_m < 0.5
    assert m.false_alarms <= 0.03


def test_landmarks_that_revisit_nothing_are_not_matched():
    # 15 new landmarks among 80 old ones: chance alignments of 6 or 7 pairs exist among the thousands of motions
    # tried (with the false-alarm test off, seeds 0 and 1 give one); the test refuses every one.
    chance = 0
    for seed in range(8):
        young, old, _ = _scene(seed, n_old=80, n_revisited=0, n_new=15)
        allowed = np.ones((len(young), len(old)), dtype=bool)
        kw = {"tol_m": 1.0, "max_rotation_rad": 0.6, "max_shift_m": 20.0, "min_matches": 3}
        assert match_constellation(young, old, allowed, **kw) is None
        chance += match_constellation(young, old, allowed, max_false_alarms=np.inf, **kw) is not None
    assert chance >= 1


def test_a_regular_grid_is_ambiguous_and_refused():
    # Trees planted on a 5 m grid: a row of young landmarks fits one column as well as the next.
    g = np.array([(5.0 * i, 5.0 * j) for i in range(8) for j in range(8)])
    young = g[[9, 10, 11, 12]] + np.array([0.3, 0.2])
    allowed = np.ones((len(young), len(g)), dtype=bool)
    assert (
        match_constellation(
            young, g, allowed, tol_m=1.0, max_rotation_rad=0.3, max_shift_m=12.0, min_matches=3
        )
        is None
    )


def test_pairs_never_allowed_are_never_made():
    young, old, idx = _scene(0)
    allowed = np.ones((len(young), len(old)), dtype=bool)
    allowed[0, idx[0]] = False  # e.g. the two were seen in one scan: distinct landmarks
    m = match_constellation(
        young,
        old,
        allowed,
        tol_m=1.0,
        max_rotation_rad=0.6,
        max_shift_m=20.0,
        min_matches=3,
        max_false_alarms=1.0,
    )
    # The forbidden pair is left out; the other five revisited landmarks are still paired with what they are,
    # and the motion is still the drift's
    truth = {(k, int(j)) for k, j in enumerate(idx)}
    assert {tuple(p) for p in m.pairs} == truth - {(0, int(idx[0]))}
    assert m.rotation_rad == pytest.approx(-0.35, abs=0.05)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("loop_closure_min_matches", 1),
        ("loop_closure_min_matches", -2),
        ("loop_closure_sigmas", 0.0),
        ("loop_closure_tolerance_m", float("nan")),
        ("loop_closure_false_alarms", -1.0),
        ("loop_closure_window_steps", 0),
    ],
)
def test_bad_loop_closure_settings_name_the_field(field, value):
    with pytest.raises(SwarmInputError, match=field):
        SlamConfig(association="jcbb", **{field: value})


def _owners(est, ds) -> dict[int, int]:
    """The true landmark most of each estimator key's sightings belong to (from the association log)."""
    import collections

    votes: dict[int, collections.Counter] = collections.defaultdict(collections.Counter)
    scans = ds.scans()
    for t, keys in enumerate(est.log.keys, 1):
        for i, k in zip(scans[t], keys):
            if k >= 0:
                votes[int(k)][int(ds.obs_landmark[i])] += 1
    return {k: c.most_common(1)[0][0] for k, c in votes.items()}


def test_long_loop_whose_truth_left_every_gate_is_closed_by_the_constellation():
    """``long_loop`` seed 0 (120 landmarks around a 250 m loop): when the loop closes the pose error is 3 m
    against a 1.3 m sigma, the revisited trees fall outside every gate and start again (without the closure:
    169 landmarks, 54 split). The constellation match must pair only landmarks that are one, and the map must
    end within 10 % of the truth's count. Before the closure, two trees seen for the first time were paired
    with the neighbours mapped at the start; the recheck after the closure (``loop_closure_recheck``) splits
    them off, and the run ends within the aim of 1.2x batch LM with the ids (5.9x without the recheck)."""
    from dataclasses import replace

    from swarm.agents.slam.datasets import regime_dataset
    from swarm.agents.slam.metrics import ate
    from swarm.agents.slam.runner import config_for, make_estimator, run_slam

    ds = regime_dataset("long_loop", 0)
    cfg = config_for(ds, "jcbb")
    assert cfg.loop_closure_min_matches > 0  # on by default
    runs = {}
    for on in (True, False):
        c = cfg if on else replace(cfg, loop_closure_min_matches=0)
        est = make_estimator("isam2", c, ds.initial_pose, track_pose_cov=False)
        runs[on] = (est, run_slam(ds, est))
    est, res = runs[True]
    _, off = runs[False]
    assert len(off.landmarks) > 1.1 * 120  # the failure the closure is for
    assert est.loop_closures, "no loop closure"
    owner = _owners(est, ds)
    pairs = [p for _, ps, _ in est.loop_closures for p in ps]
    assert len(pairs) >= 5
    assert all(owner[a] == owner[b] for a, b in pairs)
    assert abs(len(res.landmarks) - 120) <= 12
    assert ate(res.poses, ds.true_poses) < 0.8 * ate(off.poses, ds.true_poses)
    assert est.n_split >= 1 and res.diagnostics["mismatched"] == 0
    from swarm.agents.slam.isam2 import batch_with_ids

    assert ate(res.poses, ds.true_poses) <= 1.2 * ate(batch_with_ids(ds, cfg), ds.true_poses)


def _in_centimetres(ds, s: float = 100.0):
    """The same dataset with every length times ``s`` (metres to centimetres); angles unchanged."""
    from dataclasses import replace

    def xy(a: np.ndarray) -> np.ndarray:
        a = np.array(a, dtype=float)
        a[..., :2] *= s
        return a

    return replace(
        ds,
        odometry=xy(ds.odometry),
        odometry_sigma=xy(ds.odometry_sigma),
        obs_range=ds.obs_range * s,
        range_sigma=ds.range_sigma * s,
        initial_pose=xy(ds.initial_pose),
        true_poses=xy(ds.true_poses),
        true_landmarks=ds.true_landmarks * s,
    )


def test_a_loop_closure_holds_whatever_the_unit_of_length():
    """The fusion of a closure's pairs must keep the linear system well posed: fusing by a stiff tie (a 1 mm
    ``BetweenFactorPoint2``) made iSAM2's Cholesky meet an indeterminate pivot at the closure of ``long_loop``
    seed 0 once lengths were in centimetres (the tie 1e4 times stiffer against the data; in metres, Victoria Park
    at odometry x1.5). The same run in centimetres must close the loop with the right pairs, end with the
    truth's landmark count, and leave no factor joining two landmarks (a fused key leaves the graph)."""
    from dataclasses import replace

    from swarm.agents.slam.datasets import regime_dataset
    from swarm.agents.slam.isam2 import L
    from swarm.agents.slam.runner import config_for, make_estimator, run_slam

    s = 100.0
    ds = _in_centimetres(regime_dataset("long_loop", 0).prefix(670), s)
    cfg = config_for(ds, "jcbb")
    lengths = ("candidate_radius_m", "loop_closure_tolerance_m", "tentative_radius_m")
    sig = cfg.initial_pose_sigma
    cfg = replace(
        cfg,
        **{k: getattr(cfg, k) * s for k in lengths},
        initial_pose_sigma=(sig[0] * s, sig[1] * s, sig[2]),
    )
    est = make_estimator("isam2", cfg, ds.initial_pose, track_pose_cov=False)
    res = run_slam(ds, est)
    assert est.loop_closures, "no loop closure"
    owner = _owners(est, ds)
    pairs = [p for _, ps, _ in est.loop_closures for p in ps]
    assert len(pairs) >= 5 and all(owner[a] == owner[b] for a, b in pairs)
    seen = len(set(ds.obs_landmark[ds.obs_landmark >= 0]))
    assert abs(len(res.landmarks) - seen) <= 0.1 * seen
    graph = est.graph()
    landmark_keys = {L(j) for j in range(len(est._key_ids))}
    for i in range(graph.size()):
        f = graph.at(i)
        if f is not None:
            assert len(landmark_keys & set(f.keys())) <= 1, type(f).__name__
    gone = {a for a, _ in pairs}
    assert not any(est.isam.valueExists(L(a)) for a in gone)
