"""``swarm slam``: run EKF-SLAM or iSAM2 on a dataset ``.npz`` or on Victoria Park.

Examples::

    swarm slam data.npz --method ekf --association jcbb --out est.npz
    swarm slam --victoria-park --method isam2 --association known --out vp.npz
    swarm slam --victoria-park --strip-ids --method isam2 --association jcbb --out vp_jcbb.npz

The output ``.npz`` holds ``poses`` (T+1, 3), ``landmarks`` (M, 2), ``pose_cov`` (T+1, 3, 3) (each pose's
marginal when it was the newest), ``associations`` (K,) (map index per observation, -1 none) and
``landmark_ids`` (M,) (the dataset id of each landmark with ``--association known``, else -1), ``spawned`` (K,)
(which observations started a landmark) and ``diagnostics_json`` (the association diagnostics of
:func:`swarm.agents.slam.metrics.association_diagnostics` as a JSON string: observations associated, left
unassociated, starting new landmarks; with the true ids in the file also matched clutter, mismatched and split
landmarks; with the true landmarks also duplicates). The diagnostics are printed too. The file is written
atomically, after the run, so a failed run leaves nothing behind.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from swarm.commands import _checks

#: Odometry noise inflation used on Victoria Park without ids (the file's odometry covariance is too optimistic
#: to predict loop closures; chosen by hand in earlier sessions). ``--odometry-scale-steps N`` estimates the scale
#: from the data instead (:func:`swarm.agents.slam.calibration.estimate_odometry_scale`: x5.35 on this file).
#: Measured without ids with iSAM2 (whole run, RMS from batch LM with the ids), with the new-landmark likelihood
#: test: x1.5 147 landmarks, 1.00 m; x2 148, 1.30 m; x2.5 143, 2.38 m; x3 142, 2.87 m; x5.35 140, 3.84 m; x1 427
#: landmarks, 221 m (before it: x2 142, 2.48 m; x3 149, 3.97 m; x5.35 146, 46 m).
VICTORIA_PARK_UNKNOWN_ODOMETRY_SCALE = 3.0


def victoria_park_unknown_odometry_scale(method: str, mode: str = "smoothing") -> float:
    """The odometry noise inflation for Victoria Park without ids: :data:`VICTORIA_PARK_UNKNOWN_ODOMETRY_SCALE`
    for every method. (With iSAM2 a smaller inflation scores better on this file, x2: 148 landmarks and 1.30 m
    against x3's 142 and 2.87 m; it is not adopted, since it was picked by looking at this file's result.)"""
    return VICTORIA_PARK_UNKNOWN_ODOMETRY_SCALE


#: SlamConfig settings used on Victoria Park without ids: no tentative rule (the file holds no clutter), a 10 m
#: candidate radius, neither recovery of pairings beyond the 99 % gate nor merging (the inflated odometry already
#: widens the gates, and among trees a few metres apart both pair distinct trees: measured with the EKF on the
#: first 3500 steps, 73 landmarks for 82 with either, 74 without).
VICTORIA_PARK_UNKNOWN_SETTINGS: dict = {
    "min_hits": 1,
    "candidate_radius_m": 10.0,
    "recover_unambiguous": False,
    "merge_duplicates": False,
}


#: Isam2Slam options on Victoria Park, with and without ids: steps without detections (and, with ids, up to 4
#: scans) are queued and enter iSAM2 in one update (the same graph, about half the updates).
VICTORIA_PARK_ISAM2_OPTIONS: dict = {"max_deferred_scans": 4}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("data", nargs="?", type=Path, help="dataset .npz (see swarm.agents.slam.datasets)")
    parser.add_argument("--victoria-park", action="store_true", help="use GTSAM's Victoria Park dataset")
    parser.add_argument("--strip-ids", action="store_true", help="drop the landmark ids (Victoria Park)")
    parser.add_argument(
        "--steps",
        type=_checks.int_range(1, 10**9, "a step count"),
        default=None,
        help="use only the first N steps",
    )
    parser.add_argument("--method", choices=("ekf", "isam2"), default="ekf")
    parser.add_argument("--association", choices=("known", "nn", "jcbb"), default="known")
    parser.add_argument(
        "--mode", choices=("smoothing", "ekf"), default="smoothing", help="iSAM2 mode (default smoothing)"
    )
    parser.add_argument(
        "--gate-prob",
        type=_checks.float_range(0.0, 1.0, "a probability", lo_open=True, hi_open=True),
        default=0.99,
        help="chi-square gate probability, (0, 1) (default 0.99)",
    )
    parser.add_argument(
        "--min-hits",
        type=_checks.int_range(1, 10**6, "a sighting count"),
        default=None,
        help="sightings before a new landmark is kept",
    )
    parser.add_argument(
        "--odometry-sigma-scale",
        type=_checks.float_range(0.0, 1e6, "a scale", lo_open=True),
        default=None,
        help=f"inflate the odometry noise by this factor (default 1; on Victoria Park without ids "
        f"{VICTORIA_PARK_UNKNOWN_ODOMETRY_SCALE:g} unless --odometry-scale-steps estimates it)",
    )
    parser.add_argument(
        "--odometry-scale-steps",
        type=_checks.int_range(0, 10**9, "a step count"),
        default=None,
        help="without ids: estimate the odometry noise scale by variance component estimation over this many "
        "first steps (default SlamConfig.odometry_scale_steps = 0: the dataset's stated noise is used)",
    )
    parser.add_argument("--out", required=True, help="output .npz file")


def run(args: argparse.Namespace) -> int:
    import json
    import time
    from dataclasses import replace

    import numpy as np

    from swarm.agents.slam.datasets import load_dataset, victoria_park
    from swarm.agents.slam.metrics import ate, format_diagnostics, map_rmse
    from swarm.agents.slam.models import SlamConfig
    from swarm.agents.slam.runner import config_for, make_estimator, run_slam
    from swarm.errors import SwarmInputError
    from swarm.io import write_npz

    if args.victoria_park == (args.data is not None):
        raise SwarmInputError("DATA", "give exactly one of DATA.npz or --victoria-park")
    if args.strip_ids and args.association == "known":
        raise SwarmInputError(
            "--association", "'known' needs ids but --strip-ids drops them", "use nn or jcbb"
        )
    from swarm.io import check_output_file

    check_output_file(args.out, flag="--out", suffix=".npz")
    if args.steps is not None and args.steps < 1:
        raise SwarmInputError("--steps", f"must be >= 1, got {args.steps}")
    with np.errstate(all="ignore"):  # a NaN cast to an index is reported by the validation, not as a warning
        ds = victoria_park(strip_ids=args.strip_ids) if args.victoria_park else load_dataset(args.data)
    source = "victoria_park" if args.victoria_park else Path(args.data).name
    ds = _check_truth(ds, source)
    _check_magnitudes(ds, source)
    if args.steps is not None:
        ds = ds.prefix(min(args.steps, ds.n_steps))
    if ds.obs_step.size == 0:
        raise SwarmInputError(f"{source}:obs_step", f"no landmark observations in the {ds.n_steps} steps used",
                              "give a dataset with observations (SLAM has nothing to map)")  # fmt: skip
    if args.association == "known" and ds.obs_step.size and np.all(ds.obs_landmark < 0):
        raise SwarmInputError("--association", "'known' but every obs_landmark is -1", "use nn or jcbb")
    base = SlamConfig(gate_prob=args.gate_prob, new_landmark_prob=max(0.9999, args.gate_prob))
    if args.min_hits is not None:
        base = replace(base, min_hits=args.min_hits)
    elif args.victoria_park:
        base = replace(base, **VICTORIA_PARK_UNKNOWN_SETTINGS)
    if args.odometry_scale_steps is not None:
        base = replace(base, odometry_scale_steps=args.odometry_scale_steps)
    scale = args.odometry_sigma_scale
    if scale is None and args.association != "known" and base.odometry_scale_steps > 0:
        from swarm.agents.slam.calibration import estimate_odometry_scale

        t0 = time.perf_counter()
        found = estimate_odometry_scale(ds, config_for(ds, "jcbb", base))
        scale = found.scale
        print(
            f"odometry noise scale x{scale:.3f}, estimated over the first {found.steps} steps by variance "
            f"component estimation in {time.perf_counter() - t0:.2f} s (passes "
            + ", ".join(f"x{v:.3f}" for v in found.passes)
            + ")"
        )
    if scale is None:
        scale = (
            victoria_park_unknown_odometry_scale(args.method, args.mode)
            if args.victoria_park and args.association != "known"
            else 1.0
        )
    if not scale > 0:
        raise SwarmInputError("--odometry-sigma-scale", f"must be positive, got {scale}")
    ds = replace(ds, odometry_sigma=ds.odometry_sigma * scale)
    cfg = config_for(ds, args.association, base)
    kwargs = {"mode": args.mode} if args.method == "isam2" else {}
    if args.method == "isam2" and args.victoria_park and args.mode == "smoothing":
        kwargs.update(VICTORIA_PARK_ISAM2_OPTIONS)
    t0 = time.perf_counter()
    est = make_estimator(args.method, cfg, ds.initial_pose, **kwargs)
    res = run_slam(ds, est, use_ids=args.association == "known")
    elapsed = time.perf_counter() - t0
    line = (
        f"{args.method}/{args.association}: {ds.n_steps} steps, {len(ds.obs_step)} observations, "
        f"{len(res.landmarks)} landmarks in {elapsed:.2f} s"
    )
    if ds.true_poses is not None:
        line += f"; ATE {ate(res.poses, ds.true_poses):.3f} m"
    if ds.true_landmarks is not None:
        line += (
            f"; map RMSE {map_rmse(res.landmarks, ds.true_landmarks):.3f} m"
            if len(res.landmarks)
            else "; map RMSE n/a (no landmark kept)"
        )
    write_npz(
        args.out,
        poses=res.poses,
        landmarks=res.landmarks,
        pose_cov=res.pose_cov,
        associations=res.associations,
        landmark_ids=res.landmark_ids,
        spawned=res.spawned,
        diagnostics_json=np.array(json.dumps(res.diagnostics)),
    )
    print(line)
    print(f"association: {format_diagnostics(res.diagnostics)}")
    print(f"wrote {args.out}")
    return 0


def _check_truth(ds, source: str):
    """The ground truth of a dataset, when present, has the documented shapes and finite values."""
    from dataclasses import replace

    import numpy as np

    from swarm.errors import SwarmInputError

    changes = {}
    for key, shape, text in (
        ("true_poses", (ds.n_steps + 1, 3), f"({ds.n_steps + 1}, 3): a pose [x, y, yaw] per step 0..T"),
        ("true_landmarks", (None, 2), "(M, 2) with M >= 1: landmark positions [x, y]"),
    ):
        raw = getattr(ds, key)
        if raw is None:
            continue
        try:
            arr = np.asarray(raw, dtype=float)
        except (TypeError, ValueError):
            raise SwarmInputError(f"{source}:{key}", f"is not numeric (dtype {np.asarray(raw).dtype})",
                                  "store float64 values") from None  # fmt: skip
        ok = (
            arr.ndim == 2
            and arr.shape[1] == shape[1]
            and (arr.shape[0] == shape[0] if shape[0] else len(arr))
        )
        if not ok:
            raise SwarmInputError(f"{source}:{key}", f"must have shape {text}, got {arr.shape}",
                                  "fix the dataset or drop the key")  # fmt: skip
        if not np.all(np.isfinite(arr)):
            raise SwarmInputError(f"{source}:{key}", "contains NaN or infinite values", "give finite truth")
        changes[key] = arr
    return replace(ds, **changes) if changes else ds


#: Largest magnitude each dataset field may have (finite values beyond these overflow the estimators).
LIMITS = {
    "dt": 3_600.0, "odometry": 1e4, "odometry_sigma": 1e3, "obs_range": 1e6, "obs_bearing": 1e3,
    "range_sigma": 1e4, "bearing_sigma": 1e2, "initial_pose": 1e7, "true_poses": 1e9, "true_landmarks": 1e9,
}  # fmt: skip


def _check_magnitudes(ds, source: str) -> None:
    import numpy as np

    from swarm.errors import SwarmInputError

    if ds.obs_step.ndim != 1:
        raise SwarmInputError(f"{source}:obs_step", f"must have shape (K,), got {ds.obs_step.shape}",
                              "one step index per observation")  # fmt: skip
    for key, limit in LIMITS.items():
        value = getattr(ds, key)
        if value is None:
            continue
        arr = np.abs(np.asarray(value, dtype=float))
        if arr.size and float(arr.max()) > limit:
            raise SwarmInputError(f"{source}:{key}", f"holds {float(arr.max()):.3g}, beyond {limit:g}",
                                  "check the units (SI: metres, seconds, radians)")  # fmt: skip
