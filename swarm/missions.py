"""Scripted (or random) swarm missions: run an episode, log it, write the summary, plots and replay.

``run_mission`` is what ``swarm run`` and ``swarm demo`` call. Outputs in ``out_dir`` (each written atomically):

* ``summary.json``: requests served, planned and flown makespan, energy per drone, SLAM ATE per drone,
  collisions, crashes, replans, simulated and wall time;
* ``trajectories.png`` (paths over the city map), ``battery.png`` (state of charge over time),
  ``slam_error.png`` (each drone's position error);
* ``wall_distance.png`` (scenarios with wall-mounted requests): each facade approach's standoff as the camera
  measured it (Canny wall distance) and as it truly was, over time, with the target standoff, its release band
  and the release; ``summary.json`` gains ``facade_approaches`` (per approach: outcome, measured and true
  standoff at the release, measured-minus-true error over its frames) and ``camera`` (frames rendered, wall
  time per rendered frame and per Canny wall-distance estimate);
* ``replay.html``: the meshcat recording as a self-contained page (opens without a server);
* ``log.npz``: the time series behind the plots.

An interrupted run (Ctrl-C or SIGTERM; a second signal while writing is only counted) still writes all of these
for the part that ran, with ``"interrupted": true`` and ``"signal"``. A re-run into the same folder replaces the
previous set as a whole (a file this run does not write, e.g. ``replay.html`` with ``--no-replay``, is removed),
and temporaries left by a killed run are removed first.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swarm import io
from swarm.signals import Interrupted, SignalGuard

#: Every file a mission writes into its folder (a re-run replaces the whole set; see swarm.io.replace_outputs).
MISSION_OUTPUTS = (
    "log.npz",
    "trajectories.png",
    "battery.png",
    "slam_error.png",
    "estimation.png",
    "wall_distance.png",
    "replay.html",
    "summary.json",
)


@dataclass
class MissionLog:
    """Time series of one episode."""

    t: list[float]
    position: list[np.ndarray]  # (N, 3) truth
    estimate: list[np.ndarray]  # (N, 3) x, y, yaw estimates
    soc: list[np.ndarray]  # (N,)
    slam: list[np.ndarray]  # (N, 3) the SLAM's own pose

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "t": np.asarray(self.t),
            "position": np.asarray(self.position),
            "estimate": np.asarray(self.estimate),
            "soc": np.asarray(self.soc),
            "slam": np.asarray(self.slam),
        }


def run_mission(
    scenario=None,
    *,
    policy: str = "scripted",
    seed: int = 0,
    out_dir: str | Path | None = None,
    meshcat: bool = False,
    replay: bool = True,
    progress: bool = True,
    solver: str = "auto",
    env_kwargs: dict[str, Any] | None = None,
    log_sink: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Fly one mission and return its summary (also written to ``out_dir`` when given).

    Args:
        scenario: Scenario object, TOML path, or ``None`` for the embedded default.
        policy: ``scripted`` (PDP planner + cascaded control) or ``random``.
        seed: Episode seed.
        out_dir: Where to write the outputs (``None``: nothing is written).
        meshcat: Keep the live meshcat view open while flying (prints its URL).
        replay: Record the meshcat animation and write ``replay.html``.
        progress: Show a progress bar.
        solver: Planner backend for the scripted policy.
        env_kwargs: Extra :class:`~swarm.env.delivery.DeliveryEnv` arguments.
        log_sink: A dict that receives the episode's time series (``t``, ``position``, ``estimate``, ``soc``).
    """
    from swarm.env.delivery import DeliveryEnv
    from swarm.pilots import RandomPolicy, ScriptedSwarm

    if policy not in ("scripted", "random"):
        from swarm.errors import SwarmInputError

        raise SwarmInputError("--policy", f"unknown policy {policy!r}", "use scripted or random")
    kwargs = dict(env_kwargs or {})
    kwargs.setdefault("action_mode", "waypoint")
    if out_dir is not None:
        io.prepare_output_dir(out_dir, flag="out_dir")
    with SignalGuard() as guard:
        env = DeliveryEnv(scenario, record=meshcat or (replay and out_dir is not None), **kwargs)
        wall0 = time.perf_counter()
        env.reset(seed=seed)
        if env.record:
            env.render_mode = env.render_mode or "human"
            env.render()
            if meshcat and env.renderer is not None:
                print(f"meshcat: {env.renderer.url}", flush=True)
        pilot = (
            ScriptedSwarm.for_env(env, solver=solver)
            if policy == "scripted"
            else RandomPolicy(env, seed=seed)
        )
        log = MissionLog([], [], [], [], [])
        interrupted: KeyboardInterrupt | None = None
        steps = int(round(env.scenario.max_duration_s / env.dt_s))
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=steps, unit="step", desc=f"{env.scenario.name} ({policy})", leave=False)
        collisions = 0
        print(
            f"flying {env.scenario.name}: {env.n} drones, {policy} policy, seed {seed}",
            file=sys.stderr,
            flush=True,
        )
        try:
            _record(env, log)
            while env.agents:
                actions = pilot.actions(None, env.broadcast())
                for agent, order in pilot.loading_orders.items():
                    env.set_loading_order(agent, order)
                for agent, request in pilot.facade_commands.items() if policy == "scripted" else ():
                    env.approach_facade(agent, request)
                if policy == "scripted" and env.renderer is not None:
                    env.renderer.set_routes(_route_lines(pilot))
                _, _, _, _, infos = env.step(actions)
                collisions += sum(1 for a in infos.values() if a["reason"] == "collision")
                _record(env, log)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(
                        served=sum(not r.open for r in env.board.requests), agents=len(env.agents)
                    )
        except KeyboardInterrupt as exc:  # SIGINT or SIGTERM (swarm.signals.Interrupted)
            interrupted = exc
        finally:
            guard.hold()  # from here on a second signal cannot lose the outputs
            if bar is not None:
                bar.close()
        summary = summarize(env, pilot if policy == "scripted" else None, log, time.perf_counter() - wall0)
        summary.update(policy=policy, seed=seed, interrupted=interrupted is not None, collisions=collisions)
        if interrupted is not None:
            summary["signal"] = interrupted.signal_name if isinstance(interrupted, Interrupted) else "SIGINT"
        if log_sink is not None:
            log_sink.update(log.arrays())
        if out_dir is not None:
            with io.replace_outputs(out_dir, MISSION_OUTPUTS, marker="summary.json") as staging:
                write_outputs(staging, env, log, summary, replay=replay)
        env.close()
    if interrupted is not None:
        raise interrupted
    guard.raise_if_received()  # a signal while a finished run's outputs were written
    return summary


def _route_lines(pilot) -> dict[str, np.ndarray]:
    out = {}
    for i, p in enumerate(pilot.pilots):
        if p.waypoints:
            out[f"drone_{i}"] = np.array([w for w, _ in p.waypoints[p.index :]])
    return out


def _record(env, log: MissionLog) -> None:
    states = env.true_states()
    log.t.append(env.time_s)
    log.position.append(states.position.copy())
    log.estimate.append(env.perception.nav_pose.copy())  # the x, y, yaw each drone broadcasts
    log.soc.append(env.status.soc.copy())
    log.slam.append(env.perception.slam_pose())


def _last_landing_s(env, log: MissionLog) -> float | None:
    """When the last live drone came down for good (the planner's makespan ends with that landing)."""
    arr = log.arrays()
    if not len(arr["t"]):
        return None
    airborne = arr["position"][:, :, 2] > 0.35  # (T, N)
    flew = airborne.any(axis=0)
    if not flew.any():
        return None
    last = [arr["t"][np.flatnonzero(airborne[:, i])[-1]] for i in np.flatnonzero(flew)]
    return float(max(last))


def summarize(env, pilot, log: MissionLog, wall_s: float) -> dict[str, Any]:
    """The mission's figures (see the module docstring)."""
    arr = log.arrays()
    pos, est = arr["position"], arr["estimate"]
    served = [r for r in env.board.requests if not r.open]
    ate = np.sqrt(np.mean(np.sum((est[:, :, :2] - pos[:, :, :2]) ** 2, axis=2), axis=0)) if len(pos) else []
    slam = arr["slam"]
    slam_ok = len(pos) and np.isfinite(slam).all()
    slam_ate = (
        np.sqrt(np.mean(np.sum((slam[:, :, :2] - pos[:, :, :2]) ** 2, axis=2), axis=0)) if slam_ok else []
    )
    est_summary = env.perception.errors.summary()
    flown = np.sum(np.linalg.norm(np.diff(pos, axis=0), axis=2), axis=0) if len(pos) > 1 else np.zeros(env.n)
    drones = {}
    for i, agent in enumerate(env.possible_agents):
        st = env.status
        drones[agent] = {
            "energy_j": float(st.energy_j[i]),
            "energy_wh": float(st.energy_j[i]) / 3600.0,
            "final_soc": float(st.soc[i]),
            "deliveries": int(st.deliveries[i]),
            "pickups": int(st.pickups[i]),
            "distance_flown_m": float(flown[i]),
            "navigation_ate_m": float(ate[i]) if len(ate) else None,
            "slam_ate_m": float(slam_ate[i]) if len(slam_ate) else None,
            "estimation": {k: float(v[i]) for k, v in est_summary.items()},
            "status": st.reason[i] or ("alive" if st.alive[i] else "terminated"),
        }
    min_sep = min_horiz = None
    if len(pos) and env.n > 1:
        iu = np.triu_indices(env.n, 1)
        best_sep, best_horiz = np.inf, np.inf
        for k in range(0, len(pos), 50):  # in blocks of time: (T, pairs) stays small for large fleets
            p = pos[k : k + 50]
            airborne = p[:, :, 2] > 0.35
            both = airborne[:, iu[0]] & airborne[:, iu[1]]
            d = p[:, iu[0]] - p[:, iu[1]]
            best_sep = min(best_sep, float(np.where(both, np.linalg.norm(d, axis=2), np.inf).min()))
            same_layer = both & (np.abs(d[..., 2]) < 0.5)
            best_horiz = min(
                best_horiz, float(np.where(same_layer, np.hypot(d[..., 0], d[..., 1]), np.inf).min())
            )
        min_sep = best_sep if np.isfinite(best_sep) else None
        min_horiz = best_horiz if np.isfinite(best_horiz) else None
    crashes = {
        a: d["status"]
        for a, d in drones.items()
        if d["status"].startswith(("crash", "rotor", "battery", "out"))
    }
    return {
        "scenario": env.scenario.name,
        "num_drones": env.n,
        "requests_total": len(env.board.requests),
        "requests_served": len(served),
        "requests_served_names": [r.name for r in served],
        "all_served": env.board.all_served(),
        "planned_makespan_m": None if pilot is None else pilot.planned_makespan_m,
        "planned_makespan_s": None if pilot is None else pilot.planned_service_makespan_s,
        "planned_makespan_to_last_landing_s": None if pilot is None else pilot.planned_makespan_s,
        "flown_makespan_s": max((r.served_s for r in served), default=None),
        "flown_makespan_to_last_landing_s": _last_landing_s(env, log),
        "sim_time_s": env.time_s,
        "wall_time_s": wall_s,
        "real_time_factor": env.time_s / max(wall_s, 1e-9),
        "replans": 0 if pilot is None else pilot.replans,
        "crashes": crashes,
        "drones": drones,
        "mean_slam_ate_m": float(np.mean(slam_ate)) if len(slam_ate) else None,
        "mean_navigation_ate_m": float(np.mean(ate)) if len(ate) else None,
        "estimation": {k: float(np.mean(v)) for k, v in est_summary.items()},
        "min_separation_m": min_sep,
        "min_horizontal_separation_m": min_horiz,
        "facade_approaches": env.facade.summary(),
        "camera": _camera_summary(env),
    }


def _camera_summary(env) -> dict[str, Any] | None:
    """Frames rendered and their cost (None with the camera off)."""
    if not env.scenario.camera.enabled:
        return None
    fac = env.facade
    n, render_wall_s = env.camera_frames()
    estimates = len(fac.frames)
    return {"rate_hz": env.scenario.rates.camera_hz, "in_observations": env.scenario.camera.in_observations,
            "frames_rendered": n, "render_wall_s_per_frame": render_wall_s / n if n else None,
            "wall_estimates": estimates, "canny_wall_s_per_estimate": fac.canny_wall_s / estimates if estimates else None}  # fmt: skip


def _wall_distance_figure(path: Path, env) -> Path:
    """Each facade approach: measured (camera) and true standoff over time, the target band and the release."""
    import matplotlib.pyplot as plt

    rows = env.facade.summary()
    fig, axes = plt.subplots(len(rows), 1, figsize=(7, 3.2 * len(rows)), squeeze=False)
    tol = env.facade.params.tolerance_m
    for ax, rec in zip(axes[:, 0], rows):
        end = rec.get("finished_s", np.inf)
        fr = [f for f in env.facade.frames if f[2] == rec["request"] and rec["started_s"] <= f[0] <= end]
        t = np.array([f[0] for f in fr])
        meas, true = np.array([f[3] for f in fr]), np.array([f[4] for f in fr])
        ax.plot(t, true, "-", color="k", lw=1.2, label="true")
        ax.plot(t, meas, "o", ms=3, color="tab:blue", label="camera (Canny wall distance)")
        lost = ~np.isfinite(meas)
        if lost.any():
            ax.plot(t[lost], true[lost], "x", color="tab:red", label="no valid estimate (hold)")
        ax.axhspan(rec["standoff_m"] - tol, rec["standoff_m"] + tol, color="tab:green", alpha=0.15,
                   label=f"standoff {rec['standoff_m']:g} m +- {tol:g} m")  # fmt: skip
        if "release_true_m" in rec:
            ax.axvline(rec["finished_s"], color="tab:green", ls="--", lw=1)
            ax.annotate(f"release ({rec['outcome']}): true {rec['release_true_m']:.3f} m", (rec["finished_s"],
                        rec["release_true_m"]), textcoords="offset points", xytext=(-150, 25), fontsize=8)  # fmt: skip
        err = rec["max_abs_error_m"]
        ax.set_title(f"{rec['drone']} -> {rec['request']} ({rec['outcome']}); "
                     f"max |measured - true| = {err:.3f} m" if err is not None else rec["request"], fontsize=9)  # fmt: skip
        ax.set_ylabel("body-to-wall distance (m)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    saved = io.save_figure(fig, path, dpi=110)
    plt.close(fig)
    return saved


def _series_figure(path: Path, t: np.ndarray, series: np.ndarray, ylabel: str) -> Path:
    """One line per drone over time."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5))
    n = series.shape[1] if series.ndim == 2 else 0
    for i in range(n):
        ax.plot(t, series[:, i], label=f"drone_{i}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    if 0 < n <= 12:
        ax.legend(fontsize=7)
    saved = io.save_figure(fig, path, dpi=110)
    plt.close(fig)
    return saved


def _estimation_figure(path: Path, env) -> Path:
    """Estimation errors (position, velocity, attitude per axis) of every drone with their 3-sigma bands."""
    import matplotlib.pyplot as plt

    series = env.perception.errors.series
    fig, axes = plt.subplots(3, 3, figsize=(11, 7), sharex=True)
    if series:
        e = np.array([s[0] for s in series])  # (T, N, 9)
        sd3 = np.array([s[1] for s in series])
        t = env.dt_s * np.arange(1, len(e) + 1)
        labels = [
            "x (m)",
            "y (m)",
            "z (m)",
            "vx (m/s)",
            "vy (m/s)",
            "vz (m/s)",
            "roll (deg)",
            "pitch (deg)",
            "yaw (deg)",
        ]
        for k, ax in enumerate(axes.T.ravel()):
            scale = 180.0 / np.pi if k >= 6 else 1.0
            for i in range(min(env.n, 6)):
                (line,) = ax.plot(t, scale * e[:, i, k], lw=0.8)
                ax.plot(t, scale * sd3[:, i, k], "--", lw=0.6, color=line.get_color())
                ax.plot(t, -scale * sd3[:, i, k], "--", lw=0.6, color=line.get_color())
            ax.set_ylabel(labels[k])
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle("estimate minus truth (solid) and the filter's 3-sigma (dashed), per drone")
    fig.tight_layout()
    saved = io.save_figure(fig, path, dpi=100)
    plt.close(fig)
    return saved


def write_outputs(
    out: Path, env, log: MissionLog, summary: dict[str, Any], *, replay: bool = True
) -> list[Path]:
    """Write summary, plots, log and replay into ``out`` (atomically, file by file)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    out.mkdir(parents=True, exist_ok=True)
    arr = log.arrays()
    written = [io.write_npz(out / "log.npz", **arr)]
    t, pos, est, soc = arr["t"], arr["position"], arr["estimate"], arr["soc"]
    sc = env.scenario
    fig, ax = plt.subplots(figsize=(7, 7))
    for b in sc.buildings:
        ax.add_patch(Polygon(b.corners_m(), closed=True, color=b.color, alpha=0.8))
    for s in sc.stations:
        ax.plot(*s.position_m[:2], "ks", ms=10)
        ax.annotate(s.name, s.position_m[:2], textcoords="offset points", xytext=(5, 5), fontsize=8)
    for r in env.board.requests:
        ax.plot(*r.position_m, "D", color="tab:green" if not r.open else "tab:orange", ms=8)
        ax.annotate(r.name, r.position_m, textcoords="offset points", xytext=(5, -10), fontsize=8)
    for i in range(env.n):
        ax.plot(pos[:, i, 0], pos[:, i, 1], "-", lw=1.2, label=f"drone_{i}")
        ax.plot(est[:, i, 0], est[:, i, 1], ":", lw=0.8, color=ax.lines[-1].get_color())
    ax.set_xlim(0, sc.world.size_m[0])
    ax.set_ylim(0, sc.world.size_m[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(
        f"{sc.name}: {summary['requests_served']}/{summary['requests_total']} served (solid truth, dotted SLAM)"
    )
    if env.n <= 12:
        ax.legend(fontsize=7, loc="upper right")
    written.append(io.save_figure(fig, out / "trajectories.png", dpi=110))
    plt.close(fig)
    err = np.linalg.norm(est[:, :, :2] - pos[:, :, :2], axis=2) if len(pos) else np.zeros((0, env.n))
    written.append(_series_figure(out / "battery.png", t, 100 * soc, "state of charge (%)"))
    written.append(_series_figure(out / "slam_error.png", t, err, "navigation position error (m)"))
    written.append(_estimation_figure(out / "estimation.png", env))
    if env.facade.approaches:
        written.append(_wall_distance_figure(out / "wall_distance.png", env))
    if replay and env.renderer is not None and env.renderer.meshcat is not None:
        written.append(io.write_text(out / "replay.html", env.renderer.replay_html()))
    written.append(io.write_json(out / "summary.json", summary))
    return written
