"""Issue 13: every bad input is one line and exit 2 before any work, and nothing is half-written.

Each case of the issue is a test here: outputs that cannot be written, finite but absurd scenario numbers,
undecodable files, negative seeds, unusable plan counts and SLAM truth, scenarios that cannot fly, the size
guard, file modes from the umask, stale temporaries, and the meshcat server's binding. The CLI runs in-process
(``swarm.cli.main``), so an uncaught exception (a traceback) fails the test. Signals are in
``test_signals.py`` (subprocesses).
"""

from __future__ import annotations

import json
import os
import socket
import stat
import subprocess
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from swarm import io
from swarm.cli import main
from swarm.errors import SwarmInputError

SCENARIOS = Path(__file__).parent / "scenarios"
SMALL = SCENARIOS / "one_delivery.toml"
DEFAULT_TOML = resources.files("swarm").joinpath("scenarios", "default.toml").read_text("utf-8")
EXAMPLE_JSON = resources.files("swarm.planning").joinpath("examples/example.json").read_text("utf-8")


def bad(argv: list[str], start: str, capsys, *, never: Path | None = None) -> str:
    """Run the CLI; assert exit 2 and exactly one stderr line beginning ``swarm: error: <start>``."""
    rc = main([str(a) for a in argv])
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert rc == 2, (rc, captured.err)
    assert len(lines) == 1, captured.err
    assert lines[0].startswith(f"swarm: error: {start}"), lines[0]
    assert "flying" not in captured.err + captured.out  # no mission work started
    if never is not None:
        assert not never.exists(), f"{never} was written"
    return lines[0]


def scenario_file(tmp_path: Path, old: str, new: str, name: str = "sc.toml") -> Path:
    """The embedded default with one text replacement."""
    assert old in DEFAULT_TOML, old
    path = tmp_path / name
    path.write_text(DEFAULT_TOML.replace(old, new, 1), "utf-8")
    return path


# ------------------------------------------------------------------------------------------------------
# outputs, checked before any work
# ------------------------------------------------------------------------------------------------------
def test_run_out_that_is_an_existing_file_is_refused_first(tmp_path, capsys):
    out = tmp_path / "taken"
    out.write_text("keep me")
    line = bad(["run", SMALL, "--out", out, "--quiet"], "--out:", capsys)
    assert "is an existing file" in line and out.read_text() == "keep me"


def test_run_out_under_a_file_is_refused(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    bad(["run", SMALL, "--out", tmp_path / "file" / "run", "--quiet"], "--out: cannot create", capsys)
    bad(["demo", "--out", tmp_path / "file" / "demo", "--quiet"], "--out: cannot create", capsys)


def test_plan_out_naming_a_folder_is_refused_before_solving(tmp_path, capsys):
    inst = tmp_path / "example.json"
    inst.write_text(EXAMPLE_JSON)
    (tmp_path / "plans").mkdir()
    bad(["plan", inst, "--out", f"{tmp_path / 'plans'}/"], "--out: ", capsys)
    bad(["plan", inst, "--out", tmp_path / "plans"], "--out: ", capsys)
    bad(["plan", inst, "--out", f"{tmp_path / 'new'}/"], "--out: ", capsys, never=tmp_path / "new")
    assert list((tmp_path / "plans").iterdir()) == []


def _dataset(tmp_path: Path, **changes) -> Path:
    from swarm.agents.slam.datasets import SimConfig, save_dataset, simulate_dataset

    ds = simulate_dataset(SimConfig(n_steps=20, n_landmarks=6), np.random.default_rng(0))
    arrays = {k: getattr(ds, k) for k in ("dt", "odometry", "odometry_sigma", "obs_step", "obs_range",
                                          "obs_bearing", "obs_landmark", "range_sigma", "bearing_sigma",
                                          "initial_pose", "true_poses", "true_landmarks")}  # fmt: skip
    arrays.update(changes)
    path = tmp_path / "data.npz"
    np.savez(path, **{k: v for k, v in arrays.items() if v is not None})
    save_dataset  # noqa: B018 - the writer of the documented format; np.savez here lets a key be broken
    return path


def test_slam_out_with_a_trailing_slash_or_a_folder_is_refused(tmp_path, capsys):
    data = _dataset(tmp_path)
    bad(["slam", data, "--out", f"{tmp_path / 'est.npz'}/"], "--out: ", capsys, never=tmp_path / "est.npz")
    (tmp_path / "dir.npz").mkdir()
    bad(["slam", data, "--out", tmp_path / "dir.npz"], "--out: ", capsys)
    bad(["slam", data, "--out", tmp_path / "est.txt"], "--out: must end in .npz", capsys)


def test_figures_verify_sweep_out_that_is_a_file_is_refused(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    bad(["figures", "--out", f], "--out: ", capsys)
    bad(["verify", "--out", f], "--out: ", capsys)
    bad(["sweep", SMALL, "--seeds", "0:1", "--quiet", "--out", f], "--out: ", capsys)
    assert f.read_text() == "x"


# ------------------------------------------------------------------------------------------------------
# finite but absurd numbers, seeds and flags
# ------------------------------------------------------------------------------------------------------
ABSURD = [
    ("control_hz = 100.0", "control_hz = 1e308", "rates.control_hz"),
    ("mean_m_s = [1.0, 0.5, 0.0]", "mean_m_s = [1e308, 0.5, 0.0]", "wind.mean_m_s[0]"),
    ("gust_std_m_s = 0.4", "gust_std_m_s = 1e308", "wind.gust_std_m_s"),
    ("weight_kg = 0.3", "weight_kg = 1e308", "items.medkit.weight_kg"),
    ("width_px = 160", "width_px = 100000000", "camera.width_px"),
    ("max_duration_s = 300.0", "max_duration_s = 1e308", "max_duration_s"),
    ("seed = 0", "seed = -1", "seed"),
    ("layer_spacing_m = 0.3", "layer_spacing_m = -0.3", "world.layer_spacing_m"),
    ("imu_hz = 100.0", "imu_hz = 1e300", "rates.imu_hz"),
    ("ceiling_m = 30.0", "ceiling_m = 1e30", "world.ceiling_m"),
    ("charge_power_w = 400.0", "charge_power_w = 1e308", "stations[0].charge_power_w"),
]


@pytest.mark.parametrize(("old", "new", "field"), ABSURD, ids=[a[2] for a in ABSURD])
def test_absurd_scenario_numbers_are_refused_by_scenario_and_run(tmp_path, capsys, old, new, field):
    path = scenario_file(tmp_path, old, new)
    bad(["scenario", path], f"{field}: ", capsys)
    bad(["run", path, "--out", tmp_path / "out", "--quiet"], f"{field}: ", capsys, never=tmp_path / "out")


@pytest.mark.parametrize(
    ("argv", "start"),
    [
        (["--max-duration", "inf"], "--max-duration: 'inf' is not a finite number"),
        (["--max-duration", "1e308"], "--max-duration: 1e+308 is not a duration in seconds"),
        (["--max-duration", "nan"], "--max-duration: 'nan' is not a finite number"),
        (["--max-duration", "0"], "--max-duration: 0 is not a duration"),
        (["--seed", "-1"], "--seed: -1 is not a seed"),
        (["--seed", "abc"], "--seed: 'abc' is not an integer"),
        (["--seed", str(2**64)], "--seed: "),
        (["--num-drones", "0"], "--num-drones: 0 is not a fleet size"),
        (["--num-drones", "3.5"], "--num-drones: '3.5' is not an integer"),
        (["--solver", "gurobi"], "--solver: invalid choice"),
        (["--bogus"], "unrecognized arguments: --bogus"),
    ],
)
def test_bad_run_flags_name_the_flag(tmp_path, capsys, argv, start):
    line = bad(
        ["run", SMALL, "--out", tmp_path / "out", "--quiet", *argv], start, capsys, never=tmp_path / "out"
    )
    assert line.endswith("see `swarm run --help`")


def test_demo_seed_and_other_commands_flags(tmp_path, capsys):
    bad(
        ["demo", "--seed", "-1", "--out", tmp_path / "d"],
        "--seed: -1 is not a seed",
        capsys,
        never=tmp_path / "d",
    )
    bad(["plan", "--time-limit", "inf"], "--time-limit: 'inf' is not a finite number", capsys)
    bad(["plan", "--mip-rel-gap", "2"], "--mip-rel-gap: 2 is not a relative gap", capsys)
    bad(
        ["slam", "x.npz", "--out", "o.npz", "--gate-prob", "1"], "--gate-prob: 1 is not a probability", capsys
    )
    bad(["sweep", "--workers", "-2"], "--workers: -2 is not a worker count", capsys)
    bad(["figures", "--out", tmp_path / "f", "--seed", "-1"], "--seed: ", capsys, never=tmp_path / "f")
    bad(["nonsense"], "COMMAND: invalid choice", capsys)


# ------------------------------------------------------------------------------------------------------
# undecodable input files
# ------------------------------------------------------------------------------------------------------
ENCODINGS = {
    "latin-1": 'name = "caf\xe9"\n'.encode("latin-1"),
    "utf-16": DEFAULT_TOML[:200].encode("utf-16"),
    "binary": bytes(range(256)),
    "png": b"\x89PNG\r\n\x1a\n" + bytes(64),
}


@pytest.mark.parametrize("kind", sorted(ENCODINGS))
def test_undecodable_files_are_one_line_everywhere(tmp_path, capsys, kind):
    f = tmp_path / "input.toml"
    f.write_bytes(ENCODINGS[kind])
    problem = "is a binary file" if kind in ("utf-16", "binary", "png") else "is not UTF-8 text"
    for argv, start in [
        (["scenario", f], "scenario: "),
        (["run", f, "--out", tmp_path / "o", "--quiet"], "scenario: "),
        (["airframe", "--airframe", f], "--airframe: "),
        (["sdf", "--airframe", f], "--airframe: "),
        (["verify", "--gains-file", f, "--out", tmp_path / "v"], "gains-file: "),
        (["plan", f], "INSTANCE: "),
    ]:
        assert problem in bad(argv, start, capsys)
    assert not (tmp_path / "o").exists() and not (tmp_path / "v").exists()


def test_a_scenario_naming_a_non_airframe_file_fails_in_swarm_scenario(tmp_path, capsys):
    not_airframe = tmp_path / "not_an_airframe.toml"
    not_airframe.write_text('name = "x"\n')
    path = scenario_file(tmp_path, 'airframe = "seed"', f'airframe = "{not_airframe}"')
    line = bad(["scenario", path], "drones[0].airframe: ", capsys)
    assert "is not a usable airframe file" in line


def test_a_folder_a_huge_file_and_deep_nesting_are_one_line(tmp_path, capsys):
    bad(["scenario", tmp_path], "scenario: ", capsys)
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    bad(["plan", deep], "deep.json: not usable JSON", capsys)
    digits = tmp_path / "digits.toml"
    digits.write_text("seed = " + "9" * 5000 + "\n")
    bad(["scenario", digits], "digits.toml: not valid TOML", capsys)


# ------------------------------------------------------------------------------------------------------
# plan instance counts
# ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("count", "words"),
    [("NaN", "expected a whole number, got nan"), ("Infinity", "expected a whole number, got inf"),
     ("-Infinity", "expected a whole number"), (str(10**30), "is out of range"), ("1.5", "expected a whole")],
)  # fmt: skip
def test_plan_counts_that_are_not_counts(tmp_path, capsys, count, words):
    data = json.loads(EXAMPLE_JSON)
    req = data["requests"][0]
    item = next(iter(req["items"]))
    req["items"][item] = "__COUNT__"
    text = json.dumps(data).replace('"__COUNT__"', count)
    f = tmp_path / "inst.json"
    f.write_text(text)
    line = bad(["plan", f, "--out", tmp_path / "plan.json"], f"requests[0].items.{item}: ", capsys)
    assert words in line and not (tmp_path / "plan.json").exists()


# ------------------------------------------------------------------------------------------------------
# SLAM datasets: truth shapes, NaN truth, no observations
# ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("changes", "start"),
    [
        ({"true_poses": np.zeros((5, 3))}, "data.npz:true_poses: must have shape (21, 3)"),
        ({"true_poses": np.zeros((21, 2))}, "data.npz:true_poses: must have shape"),
        ({"true_landmarks": np.zeros((6,))}, "data.npz:true_landmarks: must have shape (M, 2)"),
        ({"true_landmarks": np.zeros((0, 2))}, "data.npz:true_landmarks: must have shape"),
        ({"true_poses": np.full((21, 3), np.nan)}, "data.npz:true_poses: contains NaN"),
        ({"true_landmarks": np.array([["a", "b"]])}, "data.npz:true_landmarks: is not numeric"),
        ({"obs_step": np.zeros(0, int), "obs_range": np.zeros(0), "obs_bearing": np.zeros(0),
          "obs_landmark": np.zeros(0, int)}, "data.npz:obs_step: no landmark observations"),
    ],
)  # fmt: skip
def test_slam_bad_truth_or_no_observations_writes_nothing(tmp_path, capsys, changes, start):
    data = _dataset(tmp_path, **changes)
    out = tmp_path / "est.npz"
    bad(["slam", data, "--out", out], start, capsys, never=out)


def test_slam_good_dataset_still_runs(tmp_path, capsys):
    out = tmp_path / "est.npz"
    assert main(["slam", str(_dataset(tmp_path)), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "ATE" in text and "nan" not in text and "inf" not in text and out.exists()


# ------------------------------------------------------------------------------------------------------
# scenarios that cannot fly
# ------------------------------------------------------------------------------------------------------
CANNOT_FLY = [
    ("start_m = [5.0, 42.5, 0.1]", "start_m = [5.0, 37.7, 0.1]", "drones[1].start_m: ", "start 0.20 m apart"),
    ("start_m = [5.0, 37.5, 0.1]", "start_m = [5.0, 37.5, 45.0]", "drones[0].start_m: ", "above the ceiling"),
    ("weight_kg = 0.5", "weight_kg = 15.0", "drones[1].load: ", "over the drone's payload capacity of 1 kg"),
    ("position_m = [5.0, 40.0, 0.0]", "position_m = [5.0, 40.0, -1.0]", "stations[0].position_m: ",
     "below the ground"),
    ("layer_spacing_m = 0.3", "layer_spacing_m = -0.3", "world.layer_spacing_m: ", "outside the range"),
    ("layer_spacing_m = 0.3", "layer_spacing_m = 1.6", "world.layer_spacing_m: ", "cruise layers"),
    ('name = "drone_2"\nairframe = "seed"', 'name = "drone_2"\nairframe = "seed"\ncapacity_kg = 5.0',
     "drones[2].capacity_kg: ", "is over the airframe 'seed'"),
    ("arrival_s = 40.0", "arrival_s = 1e9", "requests[4].arrival_s: ", "outside the range"),
]  # fmt: skip


@pytest.mark.parametrize(("old", "new", "start", "words"), CANNOT_FLY, ids=[c[3] for c in CANNOT_FLY])
def test_scenarios_that_cannot_fly_fail_in_swarm_scenario(tmp_path, capsys, old, new, start, words):
    line = bad(["scenario", scenario_file(tmp_path, old, new)], start, capsys)
    assert words in line


def test_the_ranges_are_stated_in_the_schema_documentation():
    from swarm.scenario import Camera, Rates, Scenario, Wind, World

    assert "[10, 2000] Hz" in Rates.__doc__ and "[-30, 30] m/s" in Wind.__doc__
    assert "[8, 4096] px" in Camera.__doc__ and "(0, 86 400] s" in Scenario.__doc__
    assert "(0, 500] m" in World.__doc__


# ------------------------------------------------------------------------------------------------------
# the size guard
# ------------------------------------------------------------------------------------------------------
def test_size_guard_refuses_a_huge_fleet_with_the_estimate(tmp_path, capsys):
    line = bad(["run", SMALL, "--num-drones", "600", "--out", tmp_path / "o", "--quiet"], "--num-drones: ",
               capsys, never=tmp_path / "o")  # fmt: skip
    assert "600 drones (drake physics): about" in line and "GB" in line and "pass --force" in line


def test_size_estimate_against_the_measured_drake_costs():
    """benchmarks/sizing.py at 100 and 300 drones (CPU time, RSS): 1.84 / 13.3 s build, 10.2 / 60.6 s per
    simulated s, 301 / 897 MB peak. The estimate is within a factor 1.5 of each."""
    from swarm.scenario import Scenario
    from swarm.sizing import check_size, estimate

    sc = Scenario.default()
    for n, build, step, rss in ((100, 1.84, 10.2, 301e6), (300, 13.3, 60.6, 897e6)):
        e = estimate(sc, "drake", num_drones=n)
        for got, want in ((e.build_wall_s, build), (e.wall_per_sim_s, step), (e.memory_bytes, rss)):
            assert want / 1.5 < got < want * 1.5, (n, got, want)
        assert e.to_dict()["total_wall_s"] == pytest.approx(e.build_wall_s + e.wall_per_sim_s * 300.0)
    assert (
        estimate(sc, "fast", num_drones=500).wall_per_sim_s < estimate(sc, num_drones=500).wall_per_sim_s / 4
    )
    assert check_size(sc).num_drones == 3
    with pytest.raises(SwarmInputError, match="^--num-drones: too large for this machine: 500 drones"):
        check_size(sc, num_drones=500)
    assert check_size(sc, force=True, num_drones=500).num_drones == 500
    with pytest.raises(SwarmInputError, match="over half of the 100 MB available"):
        check_size(sc, available_bytes=100e6)
    with pytest.raises(SwarmInputError, match="backend: unknown physics backend 'bullet'"):
        estimate(sc, "bullet")


# ------------------------------------------------------------------------------------------------------
# files: modes from the umask, stale temporaries, a run's outputs replaced as a set
# ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("mask", [0o022, 0o027, 0o077])
def test_written_files_get_the_umask_mode(tmp_path, mask):
    old = os.umask(mask)
    try:
        for path in (io.write_text(tmp_path / "a.txt", "x"), io.write_json(tmp_path / "b.json", {"a": 1}),
                     io.write_npz(tmp_path / "c.npz", a=np.zeros(2))):  # fmt: skip
            assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask
        assert io.umask() == mask
    finally:
        os.umask(old)


def _dead_pid() -> int:
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid


def test_stale_temporaries_of_dead_runs_are_removed_live_ones_kept(tmp_path):
    dead, live = _dead_pid(), os.getpid()
    (tmp_path / f".summary.json.{dead}.abc123.tmp").write_text("torn")
    (tmp_path / f".log.npz.{live}.abc123.tmp").write_text("being written")
    (tmp_path / f".staging.{dead}.zz9").mkdir()
    (tmp_path / f".staging.{dead}.zz9" / "summary.json").write_text("{}")
    legacy = tmp_path / ".replay.html.k3j2h1g0.tmp"
    legacy.write_text("old")
    os.utime(legacy, (1e9, 1e9))
    (tmp_path / "summary.json").write_text("{}")
    removed = io.clean_stale_temporaries(tmp_path)
    assert sorted(p.name for p in removed) == sorted(
        [f".summary.json.{dead}.abc123.tmp", f".staging.{dead}.zz9", ".replay.html.k3j2h1g0.tmp"]
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == [f".log.npz.{live}.abc123.tmp", "summary.json"]


def test_replace_outputs_swaps_the_whole_set_and_drops_the_old_extras(tmp_path):
    for name in ("summary.json", "replay.html", "log.npz", "notes.txt"):
        (tmp_path / name).write_text("old")
    with io.replace_outputs(
        tmp_path, ("summary.json", "replay.html", "log.npz"), marker="summary.json"
    ) as st:
        io.write_text(st / "log.npz", "new")
        io.write_text(st / "summary.json", "new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.npz", "notes.txt", "summary.json"]
    assert (tmp_path / "summary.json").read_text() == "new" and (tmp_path / "notes.txt").read_text() == "old"
    with pytest.raises(RuntimeError), io.replace_outputs(tmp_path, ("summary.json",)) as st:  # a failed run
        io.write_text(st / "summary.json", "half")
        raise RuntimeError
    assert (tmp_path / "summary.json").read_text() == "new"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


# ------------------------------------------------------------------------------------------------------
# the meshcat server is not open to the network
# ------------------------------------------------------------------------------------------------------
def _non_loopback_ipv4() -> str | None:
    try:
        out = subprocess.run(["hostname", "-I"], capture_output=True, text=True, timeout=5).stdout.split()
    except (OSError, subprocess.SubprocessError):
        out = []
    addrs = [a for a in out if ":" not in a and not a.startswith("127.")]
    if not addrs:  # the address of the default route, without sending anything
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.connect(("192.0.2.1", 9))
                addrs = [a for a in [s.getsockname()[0]] if not a.startswith("127.") and a != "0.0.0.0"]
            except OSError:
                pass
    return addrs[0] if addrs else None


def _reachable(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(2.0)
        return s.connect_ex((host, port)) == 0


def test_meshcat_listens_on_loopback_only(monkeypatch):
    from swarm.env.render import SwarmRenderer

    addr = _non_loopback_ipv4()
    if addr is None:
        pytest.skip("this machine has no non-loopback IPv4 address to probe from")
    monkeypatch.delenv("SWARM_MESHCAT_HOST", raising=False)
    renderer = SwarmRenderer(None, meshcat=True)  # what swarm run / demo start for the replay
    port = renderer.meshcat.port()
    assert renderer.url.startswith("http://localhost:")
    assert _reachable("127.0.0.1", port)  # the server is up ...
    assert not _reachable(addr, port)  # ... and not on the network address
    renderer.close()
    monkeypatch.setenv(
        "SWARM_MESHCAT_HOST", "0.0.0.0"
    )  # what --meshcat-host 0.0.0.0 sets: exposed on purpose
    exposed = SwarmRenderer(None, meshcat=True)
    assert _reachable(addr, exposed.meshcat.port())
    exposed.close()


def test_meshcat_host_flag_is_accepted(tmp_path, capsys):
    # the flag parses for run and demo (the next check is reached); its effect is the variable tested above
    bad(["run", tmp_path / "none.toml", "--meshcat-host", "0.0.0.0", "--out", tmp_path / "o"], "scenario: no file",
        capsys)  # fmt: skip
    (tmp_path / "f").write_text("x")
    bad(["demo", "--meshcat-host", "127.0.0.1", "--out", tmp_path / "f"], "--out: ", capsys)


def test_plan_positions_whose_distances_overflow_are_refused(tmp_path, capsys):
    data = json.loads(EXAMPLE_JSON)
    data["stations"][0]["position"] = [1e300, 0.0]
    f = tmp_path / "far.json"
    f.write_text(json.dumps(data))
    bad(["plan", f, "--out", tmp_path / "plan.json"], "positions: coordinates so large", capsys,
        never=tmp_path / "plan.json")  # fmt: skip
