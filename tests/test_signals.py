"""Signals during `swarm run` (issue 13): SIGTERM is handled like SIGINT, a second SIGINT cannot lose the
summary, a re-run into an old folder cleans what killed runs left and replaces the previous outputs as a set,
and the files get the umask's mode.

Both runs fly ``recharge.toml`` (long enough never to finish first) in subprocesses started together.
"""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

SCENARIOS = Path(__file__).parent / "scenarios"
ROOT = Path(__file__).resolve().parents[1]


def _start(out: Path, *extra: str, umask: int = 0o022) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen(
        [sys.executable, "-m", "swarm.cli", "run", str(SCENARIOS / "recharge.toml"), "--out", str(out),
         "--quiet", "--no-replay", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        preexec_fn=lambda: os.umask(umask),  # noqa: PLW1509 - only sets the child's umask
    )  # fmt: skip


def _wait_flying(proc: subprocess.Popen, timeout_s: float = 240.0) -> list[str]:
    lines, deadline = [], time.time() + timeout_s
    while time.time() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        if line.startswith("flying recharge"):
            return lines
    raise AssertionError(f"the run never started flying: {''.join(lines)[-2000:]}")


def _dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def test_sigterm_and_double_sigint_keep_the_outputs(tmp_path):
    term, twice = tmp_path / "term", tmp_path / "twice"
    term.mkdir()
    dead = _dead_pid()
    stale = [term / f".summary.json.{dead}.k2j3h4.tmp", term / f".staging.{dead}.a1b2c3"]
    stale[0].write_text("torn write of a killed run")
    stale[1].mkdir()
    (stale[1] / "log.npz").write_text("half")
    (term / "replay.html").write_text("the previous run's replay")
    (term / "summary.json").write_text('{"old": true}')
    (term / "notes.txt").write_text("not ours")
    p_term = _start(term, umask=0o027)
    p_twice = _start(twice)
    _wait_flying(p_term)
    time.sleep(1.0)
    p_term.send_signal(signal.SIGTERM)
    _wait_flying(p_twice)
    time.sleep(1.0)
    p_twice.send_signal(signal.SIGINT)
    time.sleep(0.3)  # the outputs are being summarised and written now
    p_twice.send_signal(signal.SIGINT)
    out_term, err_term = p_term.communicate(timeout=300)
    out_twice, err_twice = p_twice.communicate(timeout=300)

    assert p_term.returncode == 143, err_term[-2000:]
    assert "Traceback" not in err_term and "interrupted: partial outputs" in out_term
    summary = json.loads((term / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["signal"] == "SIGTERM"
    names = sorted(p.name for p in term.iterdir())
    # the stale temporaries are gone, the old replay is not left beside the new summary, other files stay
    assert names == [
        "battery.png",
        "estimation.png",
        "log.npz",
        "notes.txt",
        "slam_error.png",
        "summary.json",
        "trajectories.png",
    ]
    for name in names:
        if name != "notes.txt":
            assert stat.S_IMODE((term / name).stat().st_mode) == 0o640, name  # umask 027, not mkstemp's 0600

    assert p_twice.returncode == 130, err_twice[-2000:]
    assert "Traceback" not in err_twice
    summary = json.loads((twice / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["signal"] == "SIGINT"
    assert {"log.npz", "trajectories.png", "battery.png", "slam_error.png"} <= {
        p.name for p in twice.iterdir()
    }
    assert not [p for p in twice.iterdir() if p.name.startswith(".")]
    assert stat.S_IMODE((twice / "summary.json").stat().st_mode) == 0o644
