"""Multi-agent PPO on ``delivery_v0`` with RLlib: every drone acts through one shared policy.

The PettingZoo parallel env goes through RLlib's wrapper
(``ray.rllib.env.wrappers.pettingzoo_env.ParallelPettingZooEnv``); all agents map to the policy ``shared``
(parameter sharing), so the experience of the whole fleet trains one network.

Install: ``pip install torch==2.13.0`` first (the CPU build), then ``pip install -e '.[rl]'``.

Run on a local Ray (started here with ``--num-cpus``)::

    python examples/train_rllib.py --iterations 20 --out runs/rllib

or on a cluster (every node needs swarm and the ``[rl]`` extra installed)::

    python examples/train_rllib.py --address auto --num-env-runners 16 --iterations 500 --out runs/rllib

Outputs in ``--out``: ``train_rllib.json`` (per iteration: episode return mean, env steps, time) and the final
``checkpoint/`` (``Algorithm.from_checkpoint`` restores it). ``benchmarks/sweep.py`` ends with a 2-iteration
smoke run of this script.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

POLICY = "shared"


def env_creator(env_config: dict[str, Any]):
    """RLlib env factory: ``delivery_v0.parallel_env(**env_config)`` in RLlib's PettingZoo wrapper."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    from swarm import delivery_v0

    return ParallelPettingZooEnv(delivery_v0.parallel_env(**env_config))


def build_config(args: argparse.Namespace):
    """The PPO configuration: one shared policy for every drone."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    register_env("swarm_delivery_v0", env_creator)
    env_config = {
        "scenario": str(args.scenario) if args.scenario else None,
        "action_mode": args.action_mode,
        "max_duration_s": args.max_duration,
        "camera": False,
    }
    if args.num_drones:
        env_config["num_drones"] = args.num_drones
    return (
        PPOConfig()
        .environment("swarm_delivery_v0", env_config=env_config)
        .framework("torch")
        .env_runners(
            num_env_runners=args.num_env_runners,
            num_envs_per_env_runner=1,
            rollout_fragment_length="auto",
        )
        .learners(num_learners=0)
        .multi_agent(policies={POLICY}, policy_mapping_fn=lambda agent_id, episode, **kwargs: POLICY)
        .rl_module(
            rl_module_spec=MultiRLModuleSpec(rl_module_specs={POLICY: RLModuleSpec()}),
            model_config=DefaultModelConfig(fcnet_hiddens=[64, 64], vf_share_layers=False),
        )
        .training(
            train_batch_size_per_learner=args.batch_size,
            minibatch_size=min(args.minibatch_size, args.batch_size),
            num_epochs=args.epochs,
            lr=args.lr,
            gamma=0.99,
        )
        .debugging(seed=args.seed)
    )


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario", nargs="?", type=Path, help="scenario TOML (default: the embedded city block)")
    p.add_argument(
        "--address", default=None, help="Ray cluster (auto, ray://HOST:10001); default: a local Ray"
    )
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray (default: all)")
    p.add_argument(
        "--num-env-runners", type=int, default=1, help="remote env runners (0: sample in the driver)"
    )
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--batch-size", type=int, default=2000, help="agent steps per training iteration")
    p.add_argument("--minibatch-size", type=int, default=256)
    p.add_argument("--epochs", type=int, default=5)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--action-mode", default="velocity", choices=("rotor", "attitude", "velocity", "waypoint"))
    p.add_argument("--max-duration", type=float, default=30.0, help="episode length (s)")
    p.add_argument("--num-drones", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs/rllib"))
    args = p.parse_args(argv)
    for name in ("iterations", "batch_size", "minibatch_size", "epochs"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if args.num_env_runners < 0:
        p.error("--num-env-runners must be >= 0")
    if not args.max_duration > 0:
        p.error("--max-duration must be > 0")
    return args


def _metric(result: dict[str, Any], *path: str) -> Any:
    node: Any = result
    for key in path:
        if not isinstance(node, dict) or key not in node:
            return None
        node = node[key]
    return node


def _total(value: Any) -> Any:
    return sum(value.values()) if isinstance(value, dict) else value


def train(args: argparse.Namespace) -> dict[str, Any]:
    """Train for ``args.iterations`` iterations; write the curve and the checkpoint into ``args.out``."""
    import ray

    from swarm import io

    if args.address:
        ray.init(address=args.address)
    else:
        ray.init(address="local", num_cpus=args.num_cpus, include_dashboard=False)
    try:
        algo = build_config(args).build_algo()
        history = []
        t0 = time.perf_counter()
        for it in range(1, args.iterations + 1):
            result = algo.train()
            row = {
                "iteration": it,
                "episode_return_mean": _metric(result, "env_runners", "episode_return_mean"),
                "episodes": _metric(result, "env_runners", "num_episodes_lifetime"),
                "env_steps": _metric(result, "num_env_steps_sampled_lifetime"),
                "agent_steps": _total(_metric(result, "num_agent_steps_sampled_lifetime")),
                "policy_loss": _metric(result, "learners", POLICY, "policy_loss"),
                "wall_s": time.perf_counter() - t0,
            }
            history.append(row)
            ret = row["episode_return_mean"]
            print(
                f"iter {it:4d}  return {'-' if ret is None else f'{ret:9.2f}'}  env steps {row['env_steps']}  "
                f"{row['wall_s']:7.1f} s",
                flush=True,
            )
        args.out.mkdir(parents=True, exist_ok=True)
        checkpoint = algo.save(str((args.out / "checkpoint").resolve()))
        path = getattr(getattr(checkpoint, "checkpoint", None), "path", None) or str(args.out / "checkpoint")
        summary = {
            "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
            "history": history,
            "checkpoint": path,
        }
        io.write_json(args.out / "train_rllib.json", summary)
        algo.stop()
        return summary
    finally:
        ray.shutdown()


def main(argv: list[str] | None = None) -> int:
    train(parse_args(argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
