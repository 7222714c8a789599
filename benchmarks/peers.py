"""Peer simulators side by side: real-time factor of gym-pybullet-drones, PyFlyt and crazyflow holding a hover.

Run: ``python benchmarks/peers.py --drones 1 10 30 100 1000 --seconds 5`` (prints a table, writes
``benchmarks/results/peers.json``). :func:`run_peers` is the entry point for ``benchmarks/env.py`` to put these
figures next to the swarm env's.

Each peer lives in its own virtualenv under ``/work/peers`` (``SWARM_PEERS_DIR`` overrides it), so its pins
never touch the project's environment, and is driven through a subprocess running a small driver script of
ours (``benchmarks/peers/*_hover.py``). Install all three (python3.11, PyPI, and gym-pybullet-drones from its
source tree: a checkout of utiasDSL/gym-pybullet-drones placed at ``/work/peers/src/gym-pybullet-drones``)::

    python benchmarks/peers.py --install            # all three
    python benchmarks/peers.py --install pyflyt     # one

which runs, per peer:

* gym-pybullet-drones: ``python3.11 -m venv /work/peers/venv-gym-pybullet-drones`` then
  ``pip install numpy scipy transforms3d matplotlib pybullet gymnasium "setuptools<81" pillow`` and
  ``pip install --no-deps -e /work/peers/src/gym-pybullet-drones`` (its stable-baselines3/torch pins are for
  its RL examples, which are not run here);
* PyFlyt: ``python3.11 -m venv /work/peers/venv-pyflyt`` then ``pip install PyFlyt``;
* crazyflow: ``python3.11 -m venv /work/peers/venv-crazyflow`` then ``pip install crazyflow``.

A peer whose virtualenv is missing is reported "not available" with the command that installs it.

What is measured, per peer and fleet size: construction (imports, world building, reset; for crazyflow also
the JAX compilation of the step, reported as ``compile_s``) is timed apart; then every drone holds a fixed
setpoint under the peer's own controller for ``--seconds`` simulated seconds or until ``--wall-cap`` wall
seconds have passed (``capped`` and the partial ``sim_s`` say so). ``rtf`` is simulated seconds per wall second
of the stepping loop; ``rtf_cpu`` per second of the driver's CPU time, which is less sensitive to other jobs on a
shared machine (the 1-minute load average is stored with each row). All drivers run with one thread
(``OMP_NUM_THREADS=1`` and friends; XLA's CPU client single-threaded for crazyflow), as the swarm env does.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
DRIVERS = HERE / "peers"
RESULTS = HERE / "results"
PEERS_DIR = Path(os.environ.get("SWARM_PEERS_DIR", "/work/peers"))
PYTHON = "python3.11"
BUILD_TIMEOUT_S = 600.0  # imports, construction and (crazyflow) compilation, on top of the wall cap
ONE_THREAD = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
    "JAX_PLATFORMS": "cpu",
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
    "PYTHONWARNINGS": "ignore",
}


@dataclass(frozen=True)
class Peer:
    """One peer simulator: its virtualenv, its driver and how it is installed."""

    name: str
    driver: str
    packages: tuple[tuple[str, ...], ...]  # one ``pip install`` per tuple
    source: str = ""  # a source tree that must exist before installing ("" for PyPI only)

    @property
    def venv(self) -> Path:
        return PEERS_DIR / f"venv-{self.name}"

    @property
    def python(self) -> Path:
        return self.venv / "bin" / "python"

    def available(self) -> bool:
        return self.python.exists() and (self.venv / ".swarm-installed").exists()

    def install_command(self) -> str:
        return f"python benchmarks/peers.py --install {self.name}"


def _peers() -> tuple[Peer, ...]:
    gpd_src = PEERS_DIR / "src" / "gym-pybullet-drones"
    return (
        Peer(
            "gym-pybullet-drones",
            "gym_pybullet_drones_hover.py",
            (
                (
                    "numpy",
                    "scipy",
                    "transforms3d",
                    "matplotlib",
                    "pybullet",
                    "gymnasium",
                    "setuptools<81",
                    "pillow",
                ),
                ("--no-deps", "-e", str(gpd_src)),
            ),
            source=str(gpd_src),
        ),
        Peer("pyflyt", "pyflyt_hover.py", (("PyFlyt",),)),
        Peer("crazyflow", "crazyflow_hover.py", (("crazyflow",),)),
    )


PEERS = _peers()


def install(names: list[str] | None = None) -> int:
    """Create the virtualenvs of the named peers (all when ``None``) and install each peer into its own."""
    failed = 0
    for peer in PEERS:
        if names and peer.name not in names:
            continue
        if peer.source and not Path(peer.source).is_dir():
            print(
                f"{peer.name}: its source tree is missing at {peer.source}; place it there first",
                file=sys.stderr,
            )
            failed += 1
            continue
        print(f"{peer.name}: installing into {peer.venv}", flush=True)
        try:
            subprocess.run([PYTHON, "-m", "venv", str(peer.venv)], check=True)
            for pkgs in peer.packages:
                subprocess.run([str(peer.python), "-m", "pip", "install", "-q", *pkgs], check=True)
        except (OSError, subprocess.CalledProcessError) as exc:
            print(f"{peer.name}: install failed ({exc})", file=sys.stderr)
            failed += 1
            continue
        (peer.venv / ".swarm-installed").write_text(time.strftime("%Y-%m-%dT%H:%M:%SZ\n", time.gmtime()))
    return 1 if failed else 0


def run_one(
    peer: Peer, n: int, sim_seconds: float, *, wall_cap_s: float = 60.0, timeout_s: float = 900.0
) -> dict:
    """One driver run in its own process: the driver's JSON row, or a row saying why there is none."""
    row: dict[str, Any] = {"peer": peer.name, "drones": n}
    if not peer.available():
        return row | {"status": "not available", "install": peer.install_command()}
    cmd = [str(peer.python), str(DRIVERS / peer.driver), "--drones", str(n), "--seconds", str(sim_seconds)]
    cmd += ["--wall-cap", str(wall_cap_s)]
    env = os.environ | ONE_THREAD
    t0 = time.perf_counter()
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env, cwd=DRIVERS)
    except subprocess.TimeoutExpired:
        return row | {"status": f"timed out after {timeout_s:g} s (construction included)"}
    row["process_s"] = time.perf_counter() - t0
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    if out.returncode != 0 or not lines:
        tail = (out.stderr.strip().splitlines() or ["no output"])[-1]
        return row | {"status": f"failed (exit {out.returncode}): {tail[:200]}"}
    data = json.loads(lines[-1])
    wall, cpu = max(data["wall_s"], 1e-9), max(data["cpu_s"], 1e-9)
    return (
        row
        | data
        | {
            "status": "capped" if data["capped"] else "ok",
            "rtf": data["sim_s"] / wall,
            "rtf_cpu": data["sim_s"] / cpu,
            "drone_steps_per_s": n * data["steps"] / wall,
            "load_average_1min": os.getloadavg()[0],
        }
    )


def run_peers(
    sizes: list[int],
    sim_seconds: float,
    *,
    wall_cap_s: float = 60.0,
    peers: list[str] | None = None,
    echo: bool = False,
) -> list[dict]:
    """Every available peer at every fleet size (sizes outer, so a cut-short run has all peers' small fleets).

    A missing peer gives one "not available" row per size, with the command that installs it.
    """
    rows = []
    chosen = [q for q in PEERS if not peers or q.name in peers]
    for n in sizes:
        for peer in chosen:
            row = run_one(peer, n, sim_seconds, wall_cap_s=wall_cap_s, timeout_s=wall_cap_s + BUILD_TIMEOUT_S)
            rows.append(row)
            if echo:
                print(_line(row), flush=True)
    return rows


def _line(r: dict) -> str:
    if "rtf" not in r:
        extra = f" ({r['install']})" if "install" in r else ""
        return f"{r['peer']:>20} {r['drones']:>5}  {r['status']}{extra}"
    compile_s = f"{r['compile_s']:8.1f}" if "compile_s" in r else f"{'-':>8}"
    return (
        f"{r['peer']:>20} {r['drones']:>5} {r['rtf']:8.3g} {r['rtf_cpu']:8.3g} {r['sim_s']:7.2f} {r['wall_s']:7.1f}"
        f" {r['build_s']:8.1f} {compile_s} {r['physics_hz']:>6g} {r['control_hz']:>6g}"
        f" {r['max_setpoint_error_m']:8.3f} {r['load_average_1min']:5.1f} {r['status']}"
    )


HEADER = (
    f"{'peer':>20} {'drones':>5} {'RTF':>8} {'RTF/cpu':>8} {'sim s':>7} {'wall s':>7} {'build s':>8} {'jit s':>8}"
    f" {'phys':>6} {'ctrl':>6} {'err m':>8} {'load':>5} status"
)


def table(rows: list[dict]) -> str:
    """The rows as the fixed-width table the CLI prints."""
    return "\n".join([HEADER] + [_line(r) for r in rows])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Peer simulators' real-time factor holding a hover")
    p.add_argument("--drones", type=int, nargs="+", default=[1, 10, 30, 100, 1000])
    p.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per run")
    p.add_argument("--wall-cap", type=float, default=60.0, help="wall seconds of stepping per run at most")
    p.add_argument("--peers", nargs="+", choices=[q.name for q in PEERS], default=None)
    p.add_argument(
        "--install",
        nargs="*",
        metavar="PEER",
        default=None,
        help="create the peers' virtualenvs (all if none named)",
    )
    p.add_argument("--out", type=Path, default=RESULTS / "peers.json")
    args = p.parse_args(argv)
    if args.install is not None:
        return install(args.install or None)
    print(HEADER, flush=True)
    rows = run_peers(args.drones, args.seconds, wall_cap_s=args.wall_cap, peers=args.peers, echo=True)
    print("\n" + table(rows))
    doc = {
        "what": "peer simulators holding a hover under their own controllers; rtf = simulated s / wall s of stepping",
        "sim_seconds": args.seconds,
        "wall_cap_s": args.wall_cap,
        "cpu_count": os.cpu_count(),
        "rows": rows,
    }
    from swarm import io

    io.write_json(args.out, doc)
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
