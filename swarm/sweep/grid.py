"""The mission grid of a sweep: seeds ``A:B`` times the cartesian product of the ``--vary`` axes.

A ``--vary`` axis is ``KEY=V1,V2,...``. Values are TOML literals (``0.5``, ``3``, ``true``, ``[1.0, 0.0, 0.0]``,
``"text"``); anything that is not a TOML literal is taken as a bare string (``isam2``). Commas inside brackets
do not split values. Keys address:

* the scenario, with the dotted keys of :meth:`swarm.scenario.Scenario.with_overrides`
  (``wind.gust_std_m_s``, ``drones.0.charge``, ``num_drones``);
* the environment, as ``env.<DeliveryEnv argument>`` (``env.slam=ekf,isam2``, ``env.association=nn,jcbb``);
* the mission runner: ``policy`` (``scripted``, ``random``) and ``solver`` (the planner backend).

Every (seed, variant) pair is one :class:`MissionTask`; its :attr:`MissionTask.key` identifies its row in the
journal, so a resumed sweep skips it.
"""

from __future__ import annotations

import itertools
import tomllib
from dataclasses import dataclass, field
from typing import Any

from swarm.errors import SwarmInputError

#: keys of a variant that go to ``run_mission`` itself rather than the scenario
MISSION_KEYS = ("policy", "solver")
#: prefix of keys that go to the environment's constructor
ENV_PREFIX = "env."
#: label of the only variant of a sweep without ``--vary``
BASE_LABEL = "base"


def parse_seeds(text: str) -> tuple[int, ...]:
    """Parse ``--seeds``: ``A:B`` (half-open, ``0:200`` is 200 seeds), ``N``, or a comma list of these.

    Raises:
        SwarmInputError: naming ``--seeds`` when the text is not such a list.
    """
    fix = "write A:B with integers 0 <= A < B (e.g. 0:200), a seed N, or a comma list of these"
    seeds: list[int] = []
    parts = [p.strip() for p in str(text).split(",")]
    if not text or not all(parts):
        raise SwarmInputError("--seeds", f"{text!r} is not a seed range", fix)
    for part in parts:
        try:
            if ":" in part:
                a, b = part.split(":")
                lo, hi = int(a), int(b)
                if not 0 <= lo < hi:
                    raise SwarmInputError("--seeds", f"{part!r} is an empty or negative range", fix)
                seeds.extend(range(lo, hi))
            else:
                n = int(part)
                if n < 0:
                    raise SwarmInputError("--seeds", f"{part!r} is negative", fix)
                seeds.append(n)
        except ValueError:
            raise SwarmInputError("--seeds", f"{part!r} is not a seed range", fix) from None
    if len(set(seeds)) != len(seeds):
        raise SwarmInputError("--seeds", f"{text!r} lists a seed twice", "list each seed once")
    return tuple(seeds)


@dataclass(frozen=True)
class Axis:
    """One ``--vary`` axis: a key and its values (parsed) with the texts they were written as."""

    key: str
    values: tuple[Any, ...]
    texts: tuple[str, ...]


def _split_top_level(text: str) -> list[str]:
    out, depth, cur, quote = [], 0, [], None
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur).strip())
    return out


def _literal(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_vary(items: list[str] | tuple[str, ...] | None) -> tuple[Axis, ...]:
    """Parse the ``--vary KEY=V1,V2`` arguments into axes (syntax only; :func:`build_variants` checks keys).

    Raises:
        SwarmInputError: naming ``--vary`` for a missing ``=``, an empty key or value, or a repeated key.
    """
    fix = "write --vary KEY=V1,V2 (e.g. --vary wind.gust_std_m_s=0.0,1.0)"
    axes: list[Axis] = []
    for item in items or ():
        key, sep, rest = str(item).partition("=")
        key = key.strip()
        if not sep or not key or not rest.strip():
            raise SwarmInputError("--vary", f"{item!r} is not KEY=V1,V2", fix)
        texts = _split_top_level(rest)
        if any(not t for t in texts):
            raise SwarmInputError("--vary", f"{item!r} has an empty value", fix)
        if len(set(texts)) != len(texts):
            raise SwarmInputError("--vary", f"{item!r} lists a value twice", "list each value once")
        if any(a.key == key for a in axes):
            raise SwarmInputError("--vary", f"key {key!r} is given twice", "give each key once")
        axes.append(Axis(key, tuple(_literal(t) for t in texts), tuple(texts)))
    return tuple(axes)


@dataclass(frozen=True)
class Variant:
    """One point of the product of the axes.

    Attributes:
        label: ``key=text`` pairs joined by ``;`` (``base`` without axes): the variant's name in the results.
        values: The parsed value of each key.
        scenario: The scenario with this variant's overrides applied.
        env_kwargs: Extra environment arguments (``env.*`` keys), on top of the sweep's.
        mission: ``policy`` / ``solver`` overrides.
    """

    label: str
    values: dict[str, Any] = field(default_factory=dict)
    scenario: Any = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    mission: dict[str, Any] = field(default_factory=dict)


def _env_arguments() -> set[str]:
    import inspect

    from swarm.env.delivery import DeliveryEnv

    return {n for n in inspect.signature(DeliveryEnv.__init__).parameters if n not in ("self", "scenario")}


def build_variants(scenario, axes: tuple[Axis, ...]) -> tuple[Variant, ...]:
    """The cartesian product of the axes, each applied to ``scenario`` (checked here, before any mission).

    Raises:
        SwarmInputError: naming ``--vary`` when a key does not exist or a value makes the scenario invalid.
    """
    if not axes:
        return (Variant(BASE_LABEL, {}, scenario, {}, {}),)
    env_names = None
    for axis in axes:
        if axis.key.startswith(ENV_PREFIX):
            env_names = _env_arguments() if env_names is None else env_names
            name = axis.key[len(ENV_PREFIX) :]
            if name not in env_names:
                raise SwarmInputError("--vary", f"{axis.key!r} is not an environment argument",
                                      f"use env.<one of {', '.join(sorted(env_names))}>")  # fmt: skip
        elif axis.key == "policy":
            bad = [t for v, t in zip(axis.values, axis.texts) if v not in ("scripted", "random")]
            if bad:
                raise SwarmInputError("--vary", f"policy {bad[0]!r} is unknown", "use scripted or random")
    variants = []
    for combo in itertools.product(*(range(len(a.values)) for a in axes)):
        values, overrides, env_kwargs, mission, label = {}, {}, {}, {}, []
        for axis, k in zip(axes, combo):
            value = axis.values[k]
            values[axis.key] = value
            label.append(f"{axis.key}={axis.texts[k]}")
            if axis.key.startswith(ENV_PREFIX):
                env_kwargs[axis.key[len(ENV_PREFIX) :]] = value
            elif axis.key in MISSION_KEYS:
                mission[axis.key] = value
            else:
                overrides[axis.key] = value
        text = ";".join(label)
        try:
            sc = scenario.with_overrides(overrides) if overrides else scenario
        except SwarmInputError as exc:
            raise SwarmInputError("--vary", f"{text}: {exc}", "check the key and value") from None
        except (ValueError, IndexError, TypeError, AttributeError) as exc:
            raise SwarmInputError(
                "--vary", f"{text}: {type(exc).__name__}: {exc}", "check the dotted key"
            ) from None
        variants.append(Variant(text, values, sc, env_kwargs, mission))
    return tuple(variants)


@dataclass(frozen=True)
class Fault:
    """A fault injected into one mission, to exercise the sweep's fault handling (tests, drills).

    Attributes:
        seed: The mission's seed.
        variant: The mission's variant label (``None``: every variant of that seed).
        kind: ``raise`` (the mission raises ``RuntimeError``), or ``exit`` (the worker process exits at once,
            as if killed; with ``marker`` only while that file does not exist, and the file is created first,
            so the retry runs normally).
        marker: Path of the once-only marker for ``exit`` (``None``: exit on every attempt).
    """

    seed: int
    variant: str | None = None
    kind: str = "raise"
    marker: str | None = None

    def matches(self, seed: int, variant: str) -> bool:
        return self.seed == seed and (self.variant is None or self.variant == variant)


@dataclass(frozen=True)
class MissionTask:
    """One mission of the grid (everything a worker needs; picklable).

    Attributes:
        seed: Episode seed.
        variant: Variant label.
        index: Position in the grid (variant-major), used to order the results.
        scenario: The scenario with the variant applied.
        policy: ``scripted`` or ``random``.
        solver: Planner backend.
        env_kwargs: Environment arguments.
        values: The variant's parsed values (become ``vary.<key>`` columns).
        fault: An injected fault, if any.
    """

    seed: int
    variant: str
    index: int
    scenario: Any
    policy: str = "scripted"
    solver: str = "auto"
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    values: dict[str, Any] = field(default_factory=dict)
    fault: Fault | None = None

    @property
    def key(self) -> tuple[int, str]:
        """The (seed, variant) pair that names this mission's row."""
        return (self.seed, self.variant)


def build_tasks(
    variants: tuple[Variant, ...],
    seeds: tuple[int, ...],
    *,
    policy: str = "scripted",
    solver: str = "auto",
    env_kwargs: dict[str, Any] | None = None,
    faults: tuple[Fault, ...] = (),
) -> list[MissionTask]:
    """Every (variant, seed) mission, variant-major, seeds in the given order."""
    tasks = []
    for v in variants:
        for s in seeds:
            fault = next((f for f in faults if f.matches(s, v.label)), None)
            tasks.append(
                MissionTask(
                    seed=s,
                    variant=v.label,
                    index=len(tasks),
                    scenario=v.scenario,
                    policy=v.mission.get("policy", policy),
                    solver=v.mission.get("solver", solver),
                    env_kwargs={**(env_kwargs or {}), **v.env_kwargs},
                    values=dict(v.values),
                    fault=fault,
                )
            )
    return tasks
