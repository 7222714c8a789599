"""The rooms keep their directions: an import-graph test over the package's source (static, by ast)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _imports(folder: str) -> dict[str, set[str]]:
    """Module path -> every absolute module it imports (including lazy imports inside functions)."""
    out = {}
    for path in sorted((ROOT / folder).rglob("*.py")):
        names = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module)
        out[str(path.relative_to(ROOT))] = names
    return out


def _offenders(folder: str, forbidden: tuple[str, ...]) -> list[str]:
    bad = []
    for mod, names in _imports(folder).items():
        for name in names:
            if any(name == f or name.startswith(f + ".") for f in forbidden):
                bad.append(f"{mod} imports {name}")
    return bad


def test_world_knows_no_brain_and_no_env():
    assert _offenders("swarm/world", ("swarm.agents", "swarm.env", "swarm.pilots", "verification")) == []


def test_agents_know_no_env_and_no_proofs():
    assert _offenders("swarm/agents", ("swarm.env", "swarm.pilots", "verification")) == []


def test_planning_knows_no_other_room():
    rooms = ("swarm.world", "swarm.agents", "swarm.env", "swarm.pilots", "swarm.missions", "swarm.sweep",
             "swarm.scenario", "verification")  # fmt: skip
    assert _offenders("swarm/planning", rooms) == []


def test_ground_station_sees_only_what_the_env_publishes():
    """The pilots may read the broadcast dataclass, nothing else of the env."""
    bad = [
        f"{mod} imports {name}"
        for mod, names in _imports("swarm/pilots").items()
        for name in names
        if name.startswith("swarm.env") and name != "swarm.env.broadcast"
    ]
    assert bad == []


def test_the_check_finds_a_forbidden_import(tmp_path, monkeypatch):
    """The test itself can fail: a planted import is reported."""
    room = tmp_path / "swarm" / "world"
    room.mkdir(parents=True)
    (room / "bad.py").write_text(
        "def f():\n    from swarm.env.delivery import DeliveryEnv\n", encoding="utf-8"
    )
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    assert _offenders("swarm/world", ("swarm.env",)) == ["swarm/world/bad.py imports swarm.env.delivery"]


#: A fleet state array indexed by a bare number (``states[:, 6:9]``, ``state[:, 5]``): the layout has one home.
_RAW_STATE_INDEX = re.compile(r"\b(?:states|state|truth_states)\[:, *\d")


def _lines_matching(folder: str, pattern: re.Pattern, home: tuple[str, ...]) -> list[tuple[str, int, str]]:
    """(path, line number, line) of every source line under ``folder`` that matches ``pattern``, except in the
    ``home`` modules (paths relative to the repository), where the one definition lives."""
    hits = []
    for path in sorted((ROOT / folder).rglob("*.py")):
        rel = str(path.relative_to(ROOT))
        if rel in home:
            continue
        for k, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if pattern.search(line):
                hits.append((rel, k, line.strip()))
    return hits


def _raw_state_indexing(folder: str) -> list[str]:
    return [
        f"{p}:{k}: {line}"
        for p, k, line in _lines_matching(folder, _RAW_STATE_INDEX, ("swarm/world/state.py",))
    ]


def test_state_is_read_through_the_named_layout():
    """Every room reads the (N, 12) state through ``swarm.world.state.STATE`` / ``FleetState``, never by number."""
    assert _raw_state_indexing("swarm") == []


def test_the_layout_check_finds_a_raw_slice(tmp_path, monkeypatch):
    (tmp_path / "swarm").mkdir()
    (tmp_path / "swarm" / "bad.py").write_text("v = states[:, 6:9]\nok = states[:, STATE.velocity]\n")
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    assert _raw_state_indexing("swarm") == ["swarm/bad.py:1: v = states[:, 6:9]"]


#: An angle wrapped by hand (``(a + pi) % (2 * pi) - pi``, ``arctan2(sin a, cos a)``) instead of the one wrap_angle.
_HAND_WRAP = re.compile(
    r"%\s*\(?(2(\.0)?\s*\*\s*(math|np)\.pi|_?TWO_PI|two_pi)|arctan2\(np\.sin|atan2\(math\.sin"
)


def _hand_wraps(folder: str) -> list[str]:
    home = ("swarm/geometry.py", "swarm/geometry_kernels.py")  # the one wrap and its compiled twin
    return [f"{p}:{k}" for p, k, _ in _lines_matching(folder, _HAND_WRAP, home)]


def test_angles_are_wrapped_in_one_place():
    """One range, [-pi, pi): every room calls swarm.geometry.wrap_angle or its compiled twin."""
    assert _hand_wraps("swarm") == [] and _hand_wraps("verification") == []


def test_the_wrap_check_finds_a_hand_wrap(tmp_path, monkeypatch):
    (tmp_path / "swarm").mkdir()
    (tmp_path / "swarm" / "bad.py").write_text(
        "y = (a + math.pi) % (2 * math.pi) - math.pi\nz = wrap_angle(a)\n"
    )
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    assert _hand_wraps("swarm") == ["swarm/bad.py:1"]
