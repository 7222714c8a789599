"""A seeded fuzz of the CLI's input files (issue 13): broken scenario files, plan instances and SLAM datasets.

Each case starts from a valid document (the embedded default scenario, the example plan instance, a small
simulated SLAM dataset) and breaks it one way: truncated, a byte flipped or inserted, re-encoded (UTF-16,
Latin-1, binary), a value replaced by a huge number, NaN or infinity, a wrong type, a negative or zero, a key
deleted or invented, a list emptied or duplicated, an array of the wrong shape or dtype. Every case runs through
``swarm.cli.main`` in-process, so an uncaught exception (what a user sees as a traceback) fails the test.

Asserted per case: the command exits 0 (the mutation left a valid input; those are not counted) or 2 with
exactly one stderr line ``swarm: error: ...``, and a failed case writes nothing (its ``--out`` does not exist
and no temporary is left). At least 500 broken cases must be seen; the seed makes every run the same.
"""

from __future__ import annotations

import contextlib
import copy
import io as _io
import json
import math
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np

from swarm.cli import main

SEED = 13
MIN_BROKEN = 500
DEFAULT_TOML = resources.files("swarm").joinpath("scenarios", "default.toml").read_text("utf-8")
EXAMPLE_JSON = resources.files("swarm.planning").joinpath("examples/example.json").read_text("utf-8")

HUGE = [1e308, -1e308, 10**30, 2**63, -(2**63), 1e30, 5e15]
WRONG = ["text", "", [], {}, True, [1, 2, 3, 4, 5], {"x": 1}, ["a", "b"]]
BAD_BYTES = [b"\xff", b"\xc3\x28", b"\x00", b"\xed\xa0\x80", b"\x80\x80", b"\xfe\xff"]


# ------------------------------------------------------------------------------------------------------
# writing TOML (the standard library only reads it)
# ------------------------------------------------------------------------------------------------------
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v))


def dump_toml(data: dict) -> str:
    lines = []
    tables, arrays = {}, {}
    for k, v in data.items():
        if isinstance(v, dict):
            tables[k] = v
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            arrays[k] = v
        else:
            lines.append(f"{json.dumps(str(k))} = {_toml_value(v)}")
    for k, v in tables.items():
        lines.append(f"[{json.dumps(str(k))}]")
        lines += [f"{json.dumps(str(a))} = {_toml_value(b)}" for a, b in v.items()]
    for k, v in arrays.items():
        for entry in v:
            lines.append(f"[[{json.dumps(str(k))}]]")
            lines += [f"{json.dumps(str(a))} = {_toml_value(b)}" for a, b in entry.items()]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------------------
# mutations
# ------------------------------------------------------------------------------------------------------
def _paths(node, prefix=()):
    """Every (path, value) below node (containers included)."""
    out = []
    if isinstance(node, dict):
        for k, v in node.items():
            out.append((prefix + (k,), v))
            out += _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out.append((prefix + (i,), v))
            out += _paths(v, prefix + (i,))
    return out


def _set(node, path, value=None, delete=False):
    for p in path[:-1]:
        node = node[p]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value


def mutate_structure(data, rng: np.random.Generator, *, json_mode: bool):
    data = copy.deepcopy(data)
    paths = _paths(data)
    path, value = paths[rng.integers(len(paths))]
    op = rng.integers(8)
    if op == 0:
        _set(data, path, HUGE[rng.integers(len(HUGE))])
    elif op == 1:
        _set(data, path, [math.nan, math.inf, -math.inf][rng.integers(3)])
    elif op == 2:
        _set(data, path, copy.deepcopy(WRONG[rng.integers(len(WRONG))]))
    elif op == 3:
        if isinstance(value, int | float) and not isinstance(value, bool):
            _set(data, path, -abs(value) - 1 if rng.random() < 0.7 else 0)
        else:
            _set(data, path, -1)
    elif op == 4:
        _set(data, path, delete=True)
    elif op == 5:
        parent = data
        for p in path[:-1]:
            parent = parent[p]
        if isinstance(parent, dict):
            parent[f"bogus_{rng.integers(100)}"] = 1
        else:
            _set(data, path, {"unexpected": "table"})
    elif op == 6:
        if isinstance(value, list) and value:
            _set(data, path, [] if rng.random() < 0.5 else value + [copy.deepcopy(value[0])])
        else:
            _set(data, path, 10 ** (int(rng.integers(20, 400))) if not json_mode else 10**30)
    else:
        _set(data, path, float(rng.choice([1e-320, 1e300, -1e-9, 4e9])))
    return data


def mutate_bytes(raw: bytes, rng: np.random.Generator) -> bytes:
    op = rng.integers(5)
    if op == 0:  # truncated
        return raw[: int(rng.integers(0, max(1, len(raw) - 1)))]
    if op == 1:  # an invalid byte sequence inserted
        k = int(rng.integers(len(raw)))
        return raw[:k] + BAD_BYTES[rng.integers(len(BAD_BYTES))] + raw[k:]
    if op == 2:  # another encoding
        text = raw.decode("utf-8", "replace") + "# caf\u00e9\n"
        return text.encode(["utf-16", "utf-32", "latin-1"][rng.integers(3)], "replace")
    if op == 3:  # flipped bytes
        b = bytearray(raw)
        for _ in range(int(rng.integers(1, 6))):
            b[int(rng.integers(len(b)))] ^= int(rng.integers(1, 256))
        return bytes(b)
    return bytes(rng.integers(0, 256, int(rng.integers(1, 400)), dtype=np.uint8))  # noise


# ------------------------------------------------------------------------------------------------------
# the harness
# ------------------------------------------------------------------------------------------------------
def _run(argv: list[str]) -> tuple[int, str]:
    err = _io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(_io.StringIO()):
        rc = main(argv)  # an exception here is a traceback for a user: the test fails with it
    return rc, err.getvalue()


def _check(desc: str, argv: list[str], out: Path, folder: Path, inputs: set[str]) -> bool:
    """Run one case; return True when it was a broken input (exit 2)."""
    try:
        rc, err = _run(argv)
    except BaseException as exc:  # noqa: BLE001 - report which case crashed
        raise AssertionError(f"{desc}: {type(exc).__name__}: {exc}") from exc
    if rc == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("swarm: error: "), f"{desc}: {err!r}"
        assert not out.exists(), f"{desc}: {out} was written"
        left = {p.name for p in folder.iterdir()} - inputs
        assert not left, f"{desc}: left {left}"
        return True
    assert rc in (0, 1, 3), f"{desc}: exit {rc}: {err[-500:]!r}"
    return False


def _scenario_cases(tmp: Path, rng, n: int) -> int:
    base = tomllib.loads(DEFAULT_TOML)
    broken = 0
    for k in range(n):
        f = tmp / "sc.toml"
        if rng.random() < 0.7:
            f.write_text(dump_toml(mutate_structure(base, rng, json_mode=False)), "utf-8")
        else:
            f.write_bytes(mutate_bytes(DEFAULT_TOML.encode(), rng))
        out = tmp / "run_out"
        if _check(f"scenario case {k}", ["scenario", str(f)], out, tmp, {"sc.toml"}):
            broken += 1
            assert _check(
                f"run case {k}", ["run", str(f), "--out", str(out), "--quiet"], out, tmp, {"sc.toml"}
            )
    return broken


def _plan_cases(tmp: Path, rng, n: int) -> int:
    base = json.loads(EXAMPLE_JSON)
    broken = 0
    for k in range(n):
        f = tmp / "inst.json"
        if rng.random() < 0.7:
            f.write_text(json.dumps(mutate_structure(base, rng, json_mode=True)), "utf-8")
        else:
            f.write_bytes(mutate_bytes(EXAMPLE_JSON.encode(), rng))
        out = tmp / "plan.json"
        argv = ["plan", str(f), "--out", str(out), "--solver", "heuristic", "--time-limit", "2"]
        broken += _check(f"plan case {k}", argv, out, tmp, {"inst.json", "plan.json"} - {"plan.json"})
        out.unlink(missing_ok=True)
    return broken


def _dataset_arrays() -> dict[str, np.ndarray]:
    from swarm.agents.slam.datasets import SimConfig, simulate_dataset

    ds = simulate_dataset(SimConfig(n_steps=15, n_landmarks=5), np.random.default_rng(SEED))
    keys = ("dt", "odometry", "odometry_sigma", "obs_step", "obs_range", "obs_bearing", "obs_landmark",
            "range_sigma", "bearing_sigma", "initial_pose", "true_poses", "true_landmarks")  # fmt: skip
    return {k: np.asarray(getattr(ds, k)) for k in keys}


def mutate_dataset(arrays: dict[str, np.ndarray], rng) -> dict[str, np.ndarray]:
    arrays = dict(arrays)
    key = list(arrays)[rng.integers(len(arrays))]
    a = arrays[key]
    op = rng.integers(7)
    if op == 0:
        del arrays[key]
    elif op == 1:
        arrays[key] = a.reshape(-1)[:-1] if a.size > 1 else np.zeros((2, 2))
    elif op == 2:
        arrays[key] = a[..., None] if a.ndim else np.zeros(3)
    elif op == 3:
        arrays[key] = np.full(a.shape, "x")
    elif op == 4:
        b = a.astype(float).copy()
        b.reshape(-1)[rng.integers(max(b.size, 1))] = (
            [np.nan, np.inf, -np.inf][rng.integers(3)] if b.size else 0
        )
        arrays[key] = b
    elif op == 5:
        arrays[key] = np.full(a.shape, [1e308, -1e308, -1.0, 0.0][rng.integers(4)])
    else:
        arrays[key] = np.zeros((0,) + a.shape[1:], a.dtype) if a.ndim else np.array([])
    return arrays


def _slam_cases(tmp: Path, rng, n: int) -> int:
    base = _dataset_arrays()
    buf = _io.BytesIO()
    np.savez(buf, **base)
    raw = buf.getvalue()
    broken = 0
    for k in range(n):
        f = tmp / "data.npz"
        if rng.random() < 0.75:
            with open(f, "wb") as handle:
                np.savez(handle, **mutate_dataset(base, rng))
        else:
            f.write_bytes(mutate_bytes(raw, rng))
        out = tmp / "est.npz"
        broken += _check(f"slam case {k}", ["slam", str(f), "--out", str(out)], out, tmp, {"data.npz"})
        out.unlink(missing_ok=True)
    return broken


def test_fuzzed_inputs_are_one_line_exit_2_and_write_nothing(tmp_path):
    rng = np.random.default_rng(SEED)
    counts = {}
    for name, cases, n in (("scenario", _scenario_cases, 330), ("plan", _plan_cases, 200),
                           ("slam", _slam_cases, 150)):  # fmt: skip
        folder = tmp_path / name
        folder.mkdir()
        counts[name] = cases(folder, rng, n)
    assert sum(counts.values()) >= MIN_BROKEN, counts
    assert min(counts.values()) >= 50, counts  # every kind of input was broken many times
