"""`swarm run` / `swarm demo` outputs, and an interrupted run that still leaves what it had."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

SCENARIOS = Path(__file__).parent / "scenarios"


def test_swarm_run_writes_summary_plots_and_replay(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "swarm.cli",
            "run",
            str(SCENARIOS / "one_delivery.toml"),
            "--out",
            str(out),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["requests_served"] == 1 and summary["interrupted"] is False
    for key in ("planned_makespan_m", "flown_makespan_s", "collisions", "crashes", "mean_slam_ate_m"):
        assert key in summary
    assert set(summary["drones"]["drone_0"]) >= {"energy_j", "slam_ate_m", "distance_flown_m"}
    for name in ("trajectories.png", "battery.png", "slam_error.png", "log.npz"):
        assert (out / name).stat().st_size > 1000
    html = (out / "replay.html").read_text()
    assert (
        "<html" in html.lower() and len(html) > 100_000
    )  # meshcat's viewer and the recorded animation inline
    assert not list(out.glob(".*.tmp"))  # atomic writes leave no temporary files


def test_interrupted_run_still_writes_its_outputs(tmp_path):
    out = tmp_path / "interrupted"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "swarm.cli",
            "run",
            str(SCENARIOS / "recharge.toml"),
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    # interrupt once the progress bar shows the flight under way (past the first plan)
    deadline, seen = time.time() + 240, ""
    while time.time() < deadline and proc.poll() is None:
        seen += os.read(proc.stderr.fileno(), 4096).decode(errors="replace")
        steps = [int(m) for m in re.findall(r"\| *(\d+)/\d+ \[", seen)]
        if steps and max(steps) >= 30:
            break
    proc.send_signal(signal.SIGINT)
    stdout, _ = proc.communicate(timeout=300)
    assert proc.returncode == 130
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True
    assert 0 < summary["sim_time_s"] < 150.0
    assert (out / "trajectories.png").exists() and (out / "replay.html").exists()


def test_bad_scenario_path_is_one_line_exit_2(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "run", str(tmp_path / "missing.toml")],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"swarm: error: scenario: no file '{tmp_path / 'missing.toml'}'; give the path of a scenario .toml"
    ]
