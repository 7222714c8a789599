"""Parameter-shared PPO on the delivery swarm (Stable-Baselines3 through SuperSuit).

Task (``examples/rl_reach.toml``): two drones leave a station, each carrying one box, and must deliver the
boxes to two sites 6 m away (either drone may serve either site); 12 s episodes, 0.2 s decision steps. The
env runs in ``waypoint`` action mode; the policy's actions are *relative* waypoints (see
:class:`RelativeWaypointTask`): a normalised offset in [-1, 1] from the drone's own position estimate, which
the cascaded controller then flies. Rewards are the env's (+10 per delivery, -0.1 per second, energy,
crash/collision penalties) plus the ``progress_per_m`` shaping term (1 per metre closer to the current goal).

One policy network is shared by both drones: SuperSuit's ``pettingzoo_env_to_vec_env_v1`` turns the parallel
env into a vector env with one slot per agent, and ``concat_vec_envs_v1`` stacks ``--envs`` copies of it.
SuperSuit's ``black_death_v3`` does not end episodes with the gymnasium terminated/truncated pair (it ends
them only when every agent is *both* terminated and truncated), so :class:`RelativeWaypointTask` keeps the
agent set fixed itself: a drone that is done observes zeros and earns 0 until the episode ends.

Run::

    .venv/bin/python examples/train_ppo.py --steps 20000 --save ppo.zip   # train, evaluate, save the model
    .venv/bin/python examples/train_ppo.py --benchmark                    # the benchmark (= benchmarks/rl.py)

The benchmark trains for ``--steps`` agent steps (default 20 000, both drones' steps count) with seed 0,
evaluates the trained policy (mean action, and sampled actions) and two random policies on the same 6
episode seeds, writes ``benchmarks/results/rl.json`` and ``benchmarks/results/rl_learning_curve.png`` and
prints a table. On this 2-core machine (shared with other jobs) the training took about 9 minutes.

Needs the ``rl`` extra: ``pip install -e '.[rl]'`` (torch, stable-baselines3, supersuit).
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from pettingzoo import ParallelEnv

from swarm.geometry import wrap_angle

HERE = Path(__file__).resolve().parent
SCENARIO = HERE / "rl_reach.toml"
REPO = HERE.parent
RESULTS = REPO / "benchmarks" / "results"


def make_delivery_env(scenario: str | Path = SCENARIO, *, progress_per_m: float = 1.0):
    """The raw delivery env of the task: waypoint mode, SLAM off (odometry dead reckoning), camera off."""
    from swarm import delivery_v0
    from swarm.env.rewards import RewardWeights

    return delivery_v0.parallel_env(
        scenario=str(scenario),
        action_mode="waypoint",
        slam="none",
        camera=False,
        reward_weights=RewardWeights(progress_per_m=progress_per_m),
    )


class RelativeWaypointTask(ParallelEnv):
    """A PettingZoo parallel env over :class:`~swarm.env.delivery.DeliveryEnv` for parameter-shared RL.

    * Actions: ``Box(-1, 1, (4,))``: horizontal offset ``reach_m * (a0, a1)`` from the drone's own position
      estimate, altitude ``z_range_m`` mapped from ``a2``, yaw offset ``a3 * pi / 4`` from its yaw estimate;
      passed on as a ``waypoint`` action (which the env clips to the world).
    * The agent set is fixed for the whole episode: a drone that terminated observes zeros and earns 0 until
      the episode ends; the episode ends (every agent done) when the wrapped env has no agents left.
    * Truncated agents carry ``info["TimeLimit.truncated"] = True`` (Stable-Baselines3 bootstraps them); at
      the end of an episode every agent's info carries ``"team_episode"``: mean return per agent, requests
      served, simulated seconds, reasons.

    Args:
        env: A ``DeliveryEnv`` in ``waypoint`` mode.
        reach_m: Largest horizontal offset of a waypoint from the drone.
        z_range_m: Altitude range of the waypoint (m).
    """

    metadata = {"name": "delivery_relative_waypoint_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, env, *, reach_m: float = 3.0, z_range_m: tuple[float, float] = (0.5, 2.5)) -> None:
        from gymnasium import spaces

        if env.action_mode != "waypoint":
            raise ValueError("RelativeWaypointTask wraps an env in waypoint mode")
        self.env = env
        self.reach_m = float(reach_m)
        self.z_range_m = (float(z_range_m[0]), float(z_range_m[1]))
        self.possible_agents = list(env.possible_agents)
        self.agents: list[str] = []
        self.render_mode = None
        self._act_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self._obs_space = env.observation_space(self.possible_agents[0])
        names = env.layout.names()
        self._ix = names.index("x_est_m")
        self._iy = names.index("y_est_m")
        self._iyaw = names.index("yaw_est_rad")
        self._last_obs: dict[str, np.ndarray] = {}
        self._returns = np.zeros(len(self.possible_agents))

    @property
    def unwrapped(self):
        return self

    def observation_space(self, agent: str):
        return self._obs_space

    def action_space(self, agent: str):
        return self._act_space

    def waypoint(self, agent: str, action: np.ndarray) -> np.ndarray:
        """The env's waypoint action for a normalised relative ``action``."""
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(4), -1.0, 1.0)
        o = self._last_obs[agent]
        z_lo, z_hi = self.z_range_m
        return np.array(
            [
                o[self._ix] + self.reach_m * a[0],
                o[self._iy] + self.reach_m * a[1],
                z_lo + 0.5 * (a[2] + 1.0) * (z_hi - z_lo),
                wrap_angle(o[self._iyaw] + a[3] * math.pi / 4),
            ],
            dtype=np.float32,
        )

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        self._last_obs = dict(obs)
        self._returns[:] = 0.0
        return obs, infos

    def step(self, actions: dict[str, np.ndarray]):
        env = self.env
        live = list(env.agents)
        wp = {a: self.waypoint(a, actions[a]) for a in live if a in actions}
        obs, rew, term, trunc, info = env.step(wp)
        over = not env.agents
        out_obs, out_rew, out_term, out_trunc, out_info = {}, {}, {}, {}, {}
        for k, a in enumerate(self.possible_agents):
            if a in obs:
                self._last_obs[a] = obs[a]
                out_obs[a] = obs[a]
                out_rew[a] = float(rew[a])
                out_term[a] = bool(term[a])
                out_trunc[a] = bool(trunc[a])
                out_info[a] = dict(info[a])
                if trunc[a] and not term[a]:
                    out_info[a]["TimeLimit.truncated"] = True
            else:  # done earlier in this episode: zeros until the episode ends
                out_obs[a] = np.zeros(self._obs_space.shape, dtype=np.float32)
                out_rew[a] = 0.0
                out_term[a] = over
                out_trunc[a] = False
                out_info[a] = {}
            self._returns[k] += out_rew[a]
        if over:
            team = {
                "r": float(np.mean(self._returns)),
                "served": int(sum(1 for r in env.board.requests if not r.open)),
                "requests": len(env.board.requests),
                "time_s": float(env.time_s),
                "reasons": list(env.status.reason),
            }
            for a in self.possible_agents:
                out_info[a]["team_episode"] = team
            self.agents = []
        return out_obs, out_rew, out_term, out_trunc, out_info

    def close(self) -> None:
        self.env.close()


def make_vec_env(n_envs: int = 2, *, num_cpus: int = 0, seed: int = 0):
    """SuperSuit: one vector slot per agent, ``n_envs`` copies stacked, as a Stable-Baselines3 VecEnv."""
    import supersuit as ss

    task = RelativeWaypointTask(make_delivery_env())
    venv = ss.pettingzoo_env_to_vec_env_v1(task)
    venv = ss.concat_vec_envs_v1(venv, n_envs, num_cpus=num_cpus, base_class="stable_baselines3")
    # SuperSuit's vector env has no seed(): Stable-Baselines3 calls it when given a seed. Seed every copy
    # here instead (copy k gets seed + k; later resets continue each env's own generator) and make seed()
    # a no-op.
    inner = venv.venv
    inner.reset(seed=seed)
    inner.seed = lambda seed=None: [None] * inner.num_envs
    return venv


def learning_curve_callback(n_agents: int):
    """A Stable-Baselines3 callback that records (agent steps, team episode return) from the infos."""
    from stable_baselines3.common.callbacks import BaseCallback

    class TeamEpisodes(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.rows: list[tuple[int, float, int, float]] = []
            self._t0 = time.perf_counter()

        def _on_step(self) -> bool:
            infos = self.locals.get("infos", [])
            for k in range(0, len(infos), n_agents):  # one entry per episode (first agent's slot)
                team = infos[k].get("team_episode")
                if team is not None:
                    self.rows.append(
                        (int(self.num_timesteps), team["r"], team["served"], time.perf_counter() - self._t0)
                    )
                    if len(self.rows) % 20 == 0:
                        last = self.rows[-20:]
                        print(
                            f"  {self.num_timesteps} agent steps, {len(self.rows)} episodes, last 20: return "
                            f"{np.mean([r[1] for r in last]):.2f}, served {np.mean([r[2] for r in last]):.2f}, "
                            f"{last[-1][3]:.0f} s",
                            flush=True,
                        )
            return True

    return TeamEpisodes()


def evaluate(policy_fn, seeds: list[int]) -> dict[str, Any]:
    """Mean per-agent episode return, requests served and crashes over episodes with the given seeds.

    Args:
        policy_fn: ``(task, observations) -> actions`` (normalised relative actions of
            :class:`RelativeWaypointTask`).
        seeds: One episode per seed.
    """
    returns, served, crashes, times = [], [], [], []
    task = RelativeWaypointTask(make_delivery_env())
    for s in seeds:
        obs, _ = task.reset(seed=s)
        team = None
        while team is None:
            acts = policy_fn(task, obs)
            obs, _, _, _, infos = task.step(acts)
            team = next(iter(infos.values())).get("team_episode")
        returns.append(team["r"])
        served.append(team["served"] / team["requests"])
        crashes.append(sum(1 for r in team["reasons"] if r not in ("", "all_requests_served")))
        times.append(team["time_s"])
    return {
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "returns": [float(r) for r in returns],
        "served_fraction": float(np.mean(served)),
        "crashed_drones_per_episode": float(np.mean(crashes)),
        "mean_episode_s": float(np.mean(times)),
    }


def random_relative(seed: int):
    """Uniform random normalised relative waypoints (the wrapped action space)."""
    rng = np.random.default_rng(seed)

    def act(task, obs):
        return {a: rng.uniform(-1.0, 1.0, 4).astype(np.float32) for a in task.env.agents}

    return act


def evaluate_env_random(seeds: list[int], seed: int = 0) -> dict[str, Any]:
    """The env's own random policy (:class:`swarm.pilots.RandomPolicy`: uniform absolute waypoints
    over the world box) on the raw env, same statistics as :func:`evaluate`."""
    from swarm.pilots import RandomPolicy

    env = make_delivery_env()
    pol = RandomPolicy(env, seed=seed)
    returns, served, crashes, times = [], [], [], []
    for s in seeds:
        env.reset(seed=s)
        total = dict.fromkeys(env.possible_agents, 0.0)
        while env.agents:
            _, rew, _, _, _ = env.step(pol.actions())
            for a, r in rew.items():
                total[a] += r
        returns.append(float(np.mean(list(total.values()))))
        served.append(sum(1 for r in env.board.requests if not r.open) / len(env.board.requests))
        crashes.append(sum(1 for r in env.status.reason if r not in ("", "all_requests_served")))
        times.append(env.time_s)
    return {
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "returns": returns,
        "served_fraction": float(np.mean(served)),
        "crashed_drones_per_episode": float(np.mean(crashes)),
        "mean_episode_s": float(np.mean(times)),
    }


def train(
    steps: int, *, seed: int = 0, n_envs: int = 2, num_cpus: int = 0, verbose: int = 0
) -> tuple[Any, Any, list[tuple[int, float, int, float]], float]:
    """Train PPO; return the model, the VecNormalize statistics, the learning-curve rows and the wall time."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(1)
    venv = make_vec_env(n_envs, num_cpus=num_cpus, seed=seed)
    venv = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=10.0)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=128,
        batch_size=128,
        n_epochs=10,
        learning_rate=5e-4,
        gamma=0.97,
        gae_lambda=0.95,
        clip_range=0.2,
        ent_coef=0.0,
        policy_kwargs={"net_arch": [64, 64], "log_std_init": -0.7},
        seed=seed,
        device="cpu",
        verbose=verbose,
    )
    cb = learning_curve_callback(len(make_delivery_env().possible_agents))
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps, callback=cb, progress_bar=False)
    wall = time.perf_counter() - t0
    venv.training = False
    return model, venv, cb.rows, wall


def ppo_policy(model, vecnorm, *, deterministic: bool = True):
    """The trained policy (its mean action, or sampled with ``deterministic=False``; seeded by the model)."""

    def act(task, obs):
        out = {}
        for a in task.env.agents:
            o = vecnorm.normalize_obs(np.asarray(obs[a], dtype=np.float32)[None])
            action, _ = model.predict(o, deterministic=deterministic)
            out[a] = np.asarray(action[0], dtype=np.float32)
        return out

    return act


def plot_curve(
    rows, random_mean: float, out: Path, *, title: str, evaluations: dict[str, float] | None = None
) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from swarm import io

    steps = np.array([r[0] for r in rows], dtype=float)
    ret = np.array([r[1] for r in rows], dtype=float)
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(steps, ret, ".", alpha=0.3, color="tab:blue", label="training episode (mean per drone)")
    if len(ret) >= 5:
        k = max(5, len(ret) // 15)
        smooth = np.convolve(ret, np.ones(k) / k, mode="valid")
        ax.plot(steps[k - 1 :], smooth, color="tab:blue", lw=2, label=f"moving mean of {k}")
    ax.axhline(random_mean, color="tab:red", ls="--", label="random policy (evaluation)")
    for (name, value), color in zip((evaluations or {}).items(), ("tab:green", "tab:olive")):
        ax.axhline(value, color=color, ls=":", label=name)
    ax.set_xlabel("agent steps (both drones, shared policy)")
    ax.set_ylabel("episode return per drone")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    return io.save_figure(fig, out, dpi=120)


def run_benchmark(
    steps: int, *, seed: int = 0, n_envs: int = 2, eval_episodes: int = 6, save: Path | None = None
) -> dict[str, Any]:
    from swarm import io

    seeds = [1000 + k for k in range(eval_episodes)]
    t0 = time.perf_counter()
    rand_rel = evaluate(random_relative(seed), seeds)
    rand_abs = evaluate_env_random(seeds, seed)
    t_rand = time.perf_counter() - t0
    model, vecnorm, rows, wall = train(steps, seed=seed, n_envs=n_envs)
    t1 = time.perf_counter()
    trained = evaluate(ppo_policy(model, vecnorm), seeds)
    model.set_random_seed(seed)
    sampled = evaluate(ppo_policy(model, vecnorm, deterministic=False), seeds)
    t_eval = time.perf_counter() - t1
    if save is not None:
        model.save(save)
        vecnorm.save(str(Path(save).with_suffix(".vecnormalize.pkl")))
    best_random = max(rand_rel["mean_return"], rand_abs["mean_return"])
    result = {
        "task": "examples/rl_reach.toml: 2 drones, 1 box each, 2 delivery sites 6 m away, 12 s episodes",
        "algorithm": "PPO (Stable-Baselines3), one policy shared by both drones, SuperSuit vector env",
        "action": "waypoint mode, relative normalised waypoints (RelativeWaypointTask, reach 3 m)",
        "reward": "env rewards + progress_per_m = 1",
        "seed": seed,
        "agent_steps": steps,
        "agent_steps_trained": int(model.num_timesteps),  # whole rollouts: rounded up to 128 x slots
        "vector_slots": 2 * n_envs,
        "train_wall_s": wall,
        "agent_steps_per_s": steps / wall,
        "eval_seeds": seeds,
        "trained": trained,
        "trained_sampled": sampled,
        "random_relative": rand_rel,
        "random_absolute": rand_abs,
        "margin_over_best_random": trained["mean_return"] - best_random,
        "random_eval_wall_s": t_rand,
        "trained_eval_wall_s": t_eval,
        "load_average_1min": os.getloadavg()[0],
        "learning_curve": [
            {"agent_steps": r[0], "team_return": r[1], "served": r[2], "wall_s": r[3]} for r in rows
        ],
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    io.write_json(RESULTS / "rl.json", result)
    plot_curve(
        rows,
        best_random,
        RESULTS / "rl_learning_curve.png",
        title=f"PPO on rl_reach ({steps} agent steps, seed {seed})",
        evaluations={
            "PPO after training, mean action (evaluation)": trained["mean_return"],
            "PPO after training, sampled actions (evaluation)": sampled["mean_return"],
        },
    )
    print(f"{'policy':<28}{'return/drone':>14}{'std':>8}{'served':>9}{'crashed/ep':>12}{'episode s':>11}")
    for name, r in (
        ("PPO (deterministic)", trained),
        ("PPO (sampled actions)", sampled),
        ("random (relative actions)", rand_rel),
        ("random (absolute waypoints)", rand_abs),
    ):
        print(
            f"{name:<28}{r['mean_return']:>14.2f}{r['std_return']:>8.2f}{r['served_fraction']:>9.2f}"
            f"{r['crashed_drones_per_episode']:>12.2f}{r['mean_episode_s']:>11.1f}"
        )
    print(
        f"trained {steps} agent steps in {wall:.0f} s ({steps / wall:.1f} steps/s, load {result['load_average_1min']:.1f});"
        f" wrote {RESULTS / 'rl.json'} and rl_learning_curve.png"
    )
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=20000, help="agent steps to train (both drones count)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--envs", type=int, default=2, help="env copies stacked by concat_vec_envs_v1")
    p.add_argument("--eval-episodes", type=int, default=6)
    p.add_argument("--benchmark", action="store_true", help="fixed-seed benchmark: JSON + PNG + table")
    p.add_argument("--save", type=Path, default=None, help="where to save the trained model (.zip)")
    args = p.parse_args(argv)
    if args.steps <= 0:
        p.error("--steps: must be positive; give the number of agent steps to train")
    if args.benchmark:
        run_benchmark(
            args.steps, seed=args.seed, n_envs=args.envs, eval_episodes=args.eval_episodes, save=args.save
        )
        return 0
    model, vecnorm, rows, wall = train(args.steps, seed=args.seed, n_envs=args.envs, verbose=1)
    seeds = [1000 + k for k in range(args.eval_episodes)]
    trained = evaluate(ppo_policy(model, vecnorm), seeds)
    rand = evaluate(random_relative(args.seed), seeds)
    print(f"trained in {wall:.0f} s: mean return per drone {trained['mean_return']:.2f} "
          f"(random {rand['mean_return']:.2f}), served {trained['served_fraction']:.2f}")  # fmt: skip
    if args.save:
        model.save(args.save)
        vecnorm.save(str(args.save.with_suffix(".vecnormalize.pkl")))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
