"""Monte Carlo sweeps: a 4-mission sweep on a local Ray with a killed worker and a failing mission, the same rows
from local processes, failures recorded, resume from the journal, the results table, the aggregate and CLI errors.

Missions are 2 s of the small test world (``tests/scenarios/small.toml``): the sweep machinery is under test,
not mission success.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from swarm.cli import main
from swarm.errors import SwarmInputError
from swarm.sweep import Fault, SweepConfig, parse_seeds, parse_vary, run_sweep
from swarm.sweep.journal import Journal, read_results, write_results
from swarm.sweep.report import aggregate
from swarm.sweep.runners import ProcessRunner, RayRunner, SerialRunner
from swarm.sweep.task import NONDETERMINISTIC, run_task

SMALL = Path(__file__).parent / "scenarios" / "small.toml"
SHORT_S = 2.0


def _config(seeds: str = "0:4", **kw) -> SweepConfig:
    kw.setdefault("max_duration_s", SHORT_S)
    return SweepConfig(scenario=SMALL, seeds=parse_seeds(seeds), progress=False, plots=False, **kw)


def _deterministic(row: dict) -> dict:
    return {k: v for k, v in row.items() if k not in NONDETERMINISTIC}


def _faults(tmp: Path) -> tuple[Fault, ...]:
    """Seed 1's worker dies on its first attempt (a marker file makes the retry run); seed 3 raises."""
    return (Fault(seed=1, kind="exit", marker=str(tmp / "seed1.killed")), Fault(seed=3, kind="raise"))


@pytest.fixture(scope="module")
def ray_sweep(tmp_path_factory):
    """The 4-mission sweep on a local Ray with 2 CPUs (one killed worker, one raising mission)."""
    try:
        import ray
    except ImportError:  # the suite installs the [ray] extra: a missing Ray is a broken install, not a skip
        pytest.fail("ray is not installed: pip install -e '.[test,ray]'")
    tmp = tmp_path_factory.mktemp("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        result = run_sweep(_config(faults=_faults(tmp)), tmp / "out", runner=RayRunner(2, max_retries=2))
    finally:
        ray.shutdown()
    return tmp, result


def test_ray_sweep_rows_retry_and_failure(ray_sweep):
    tmp, result = ray_sweep
    rows = {r["seed"]: r for r in result.rows}
    assert sorted(rows) == [0, 1, 2, 3] and result.ran == 4 and result.skipped == 0
    # the killed worker's task was retried by Ray and its mission flew
    assert (tmp / "seed1.killed").is_file()
    assert rows[1]["status"] == "ok" and rows[1]["sim_time_s"] == pytest.approx(SHORT_S)
    # the raising mission is a failed row with its error and seed; the sweep went on
    assert rows[3]["status"] == "failed" and "injected failure (seed 3" in rows[3]["error"]
    assert rows[3]["requests_served"] is None and result.failed == 1
    for s in (0, 1, 2):
        r = rows[s]
        assert r["status"] == "ok" and r["error"] is None
        assert r["requests_total"] == 2 and 0 <= r["requests_served"] <= 2 and r["num_drones"] == 2
        assert r["energy_j"] > 0 and r["mean_slam_ate_m"] >= 0
        drones = json.loads(r["drones"])
        assert sum(d["energy_j"] for d in drones.values()) == pytest.approx(r["energy_j"])
    # missions of different seeds differ (the seed reaches the wind and the sensors)
    assert len({rows[s]["energy_j"] for s in (0, 1, 2)}) == 3
    # outputs: results table, journal of 4 lines, aggregate of 4 missions with 1 failed
    assert result.results_path.is_file() and len(read_results(result.results_path)) == 4
    assert len(result.journal_path.read_text().splitlines()) == 4
    agg = json.loads((result.out_dir / "aggregate.json").read_text())["variants"]
    assert agg[0]["missions"] == 4 and agg[0]["failed"] == 1 and agg[0]["metrics"]["energy_j"]["n"] == 3


def test_processes_equal_ray(ray_sweep, tmp_path):
    """Local processes (spawn) give Ray's rows for the same seeds, a killed worker included."""
    _, ray_result = ray_sweep
    runner = ProcessRunner(2, max_retries=2)
    result = run_sweep(_config(faults=_faults(tmp_path)), tmp_path / "out", runner=runner)
    assert runner.restarts >= 1 and (tmp_path / "seed1.killed").is_file()
    assert [_deterministic(r) for r in result.rows] == [_deterministic(r) for r in ray_result.rows]


def test_worker_dying_every_time_is_recorded_failed(tmp_path):
    runner = ProcessRunner(1, max_retries=1)
    result = run_sweep(_config("5", faults=(Fault(seed=5, kind="exit"),)), tmp_path, runner=runner)
    (row,) = result.rows
    assert row["status"] == "failed" and row["seed"] == 5
    assert row["error"].startswith("WorkerDied") and "2 attempts" in row["error"]
    assert runner.restarts == 2


def test_failing_variant_recorded_and_sweep_goes_on(tmp_path):
    """A variant whose environment argument is invalid fails in the worker; the other variant's rows are fine."""
    config = _config("0:2", vary=parse_vary(["env.slam=none,bogus"]))
    result = run_sweep(config, tmp_path, runner=SerialRunner())
    by = {(r["variant"], r["seed"]): r for r in result.rows}
    assert list(by) == [
        ("env.slam=none", 0),
        ("env.slam=none", 1),
        ("env.slam=bogus", 0),
        ("env.slam=bogus", 1),
    ]
    for s in (0, 1):
        assert by[("env.slam=none", s)]["status"] == "ok"
        bad = by[("env.slam=bogus", s)]
        assert bad["status"] == "failed" and bad["seed"] == s and bad["vary.env.slam"] == "bogus"
        assert "SwarmInputError" in bad["error"] and "slam" in bad["error"]
    agg = aggregate(result.rows, ["env.slam=none", "env.slam=bogus"])
    assert [a["failed"] for a in agg] == [0, 2] and agg[1]["metrics"]["energy_j"]["n"] == 0


def test_resume_skips_finished_rows(tmp_path):
    """An interrupted sweep keeps its finished rows; the rerun runs only the rest (and a torn line's mission)."""
    calls = []

    def interrupting(task):
        if len(calls) == 2:
            raise KeyboardInterrupt
        calls.append(task.seed)
        return run_task(task)

    config = _config("0:4")
    with pytest.raises(KeyboardInterrupt):
        run_sweep(config, tmp_path, runner=SerialRunner(interrupting))
    journal = Journal(tmp_path / "journal.jsonl")
    first, bad = journal.read()
    assert [r["seed"] for r in first] == [0, 1] and bad == 0
    assert not (tmp_path / "results.parquet").exists() and not (tmp_path / "results.csv").exists()
    with open(journal.path, "a") as handle:  # a kill in the middle of writing seed 2's row
        handle.write('{"seed": 2, "variant": "base", "status": "o')
    ran = []

    def recording(task):
        ran.append(task.seed)
        return run_task(task)

    result = run_sweep(config, tmp_path, runner=SerialRunner(recording))
    assert ran == [2, 3] and result.ran == 2 and result.skipped == 2
    assert [r["seed"] for r in result.rows] == [0, 1, 2, 3]
    assert result.rows[:2] == first  # the finished rows are reused as written (same worker, same wall time)
    again = run_sweep(config, tmp_path, runner=SerialRunner(recording))
    assert again.ran == 0 and again.skipped == 4 and ran == [2, 3]
    # a resume with other settings is refused before anything runs
    with pytest.raises(SwarmInputError, match="--out.*other settings.*policy"):
        run_sweep(_config("0:4", policy="random"), tmp_path, runner=SerialRunner(recording))


def test_retry_failed_reruns_only_failures(tmp_path):
    config = _config("0:2", faults=(Fault(seed=1, kind="raise"),))
    first = run_sweep(config, tmp_path, runner=SerialRunner())
    assert [r["status"] for r in first.rows] == ["ok", "failed"]
    fixed = run_sweep(_config("0:2", retry_failed=True), tmp_path, runner=SerialRunner())
    assert fixed.ran == 1 and [r["status"] for r in fixed.rows] == ["ok", "ok"]


def test_results_csv_round_trip_and_column_order(tmp_path):
    rows = [
        {"seed": 0, "variant": "a=1", "vary.a": 1, "status": "ok", "energy_j": 1.5, "error": None},
        {"seed": 1, "variant": "a=1", "vary.a": 1, "status": "failed", "energy_j": None, "error": "E: x"},
    ]
    path = write_results(tmp_path, rows, fmt="csv")
    back = read_results(path)
    assert list(back[0])[:4] == ["seed", "variant", "vary.a", "status"]
    assert back[0]["energy_j"] == "1.5" and back[1]["energy_j"] is None and back[1]["error"] == "E: x"
    pytest.importorskip("pyarrow")
    pq = read_results(write_results(tmp_path, rows, fmt="parquet"))
    assert pq[0]["energy_j"] == 1.5 and pq[1]["energy_j"] is None and pq[0]["vary.a"] == 1


def test_aggregate_mean_and_spread():
    rows = [
        {"variant": "v", "status": "ok", "energy_j": e, "collisions": c}
        for e, c in ((1.0, 0), (2.0, 1), (4.0, 2))
    ]
    rows.append({"variant": "v", "status": "failed", "energy_j": None, "error": "E: boom"})
    (a,) = aggregate(rows)
    e = a["metrics"]["energy_j"]
    assert (a["missions"], a["failed"], a["errors"]) == (4, 1, ["E: boom"])
    assert e["n"] == 3 and e["mean"] == pytest.approx(7 / 3) and e["min"] == 1.0 and e["max"] == 4.0
    assert e["std"] == pytest.approx(math.sqrt(((1 - 7 / 3) ** 2 + (2 - 7 / 3) ** 2 + (4 - 7 / 3) ** 2) / 2))
    assert a["metrics"]["flown_makespan_s"] == {"n": 0, "mean": None, "std": None, "min": None, "max": None}


def test_grid_parsing():
    assert parse_seeds("0:3") == (0, 1, 2) and parse_seeds("7") == (7,) and parse_seeds("0:2,5") == (0, 1, 5)
    (a, b) = parse_vary(["wind.mean_m_s=[1.0, 0.0, 0.0],[2, 0, 0]", "env.slam=ekf,isam2"])
    assert a.values == ([1.0, 0.0, 0.0], [2, 0, 0]) and b.values == ("ekf", "isam2")
    assert parse_vary(["num_drones=1,3"])[0].values == (1, 3)


def test_cli_sweep_runs_and_writes_outputs(tmp_path, capsys):
    out = tmp_path / "cli"
    status = main(["sweep", str(SMALL), "--seeds", "0:2", "--vary", "num_drones=1,3", "--backend", "serial",
                   "--max-duration", "1.0", "--quiet", "--format", "csv", "--out", str(out)])  # fmt: skip
    assert status == 0
    rows = read_results(out / "results.csv")
    assert [(r["variant"], r["seed"], r["num_drones"]) for r in rows] == [
        ("num_drones=1", "0", "1"), ("num_drones=1", "1", "1"), ("num_drones=3", "0", "3"), ("num_drones=3", "1", "3"),
    ]  # fmt: skip
    assert (out / "sweep.png").stat().st_size > 10_000
    md = (out / "aggregate.md").read_text()
    assert "`num_drones=1`" in md and "`num_drones=3`" in md and "4 missions" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--seeds", "5:2"], "--seeds"),
        (["--seeds", "a:b"], "--seeds"),
        (["--seeds", "0:3,2"], "--seeds"),
        (["--vary", "wind.gust_std_m_s"], "--vary"),
        (["--vary", "wind.gust_std_m_s="], "--vary"),
        (["--vary", "wind.nope=1,2"], "--vary"),
        (["--vary", "wind.gust_std_m_s=-1,0.5"], "--vary"),
        (["--vary", "env.nope=1,2"], "--vary"),
        (["--vary", "policy=scripted,smart"], "--vary"),
        (["--workers", "0"], "--workers"),
        (["--max-duration", "0"], "--max-duration"),
        (["--backend", "processes", "--address", "auto"], "--address"),
    ],
    ids=["seeds-empty", "seeds-text", "seeds-twice", "vary-no-eq", "vary-no-value", "vary-unknown-key",
         "vary-invalid-value", "vary-unknown-env", "vary-policy", "workers", "duration", "address-no-ray"],
)  # fmt: skip
def test_cli_errors_name_the_flag(tmp_path, capsys, argv, flag):
    out = tmp_path / "never"
    assert main(["sweep", str(SMALL), "--quiet", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"swarm: error: {flag}:")
    assert not out.exists()  # nothing half-written
