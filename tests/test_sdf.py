"""The generated SDF: Drake parses it offline and reads back the airframe's mass properties and geometry."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from pydrake.geometry import Cylinder, Role, SceneGraph
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from swarm.world.airframe import Airframe
from swarm.world.sdf import airframe_to_sdf

PRESETS = ["seed", "quad_sim"]


def _parse(text: str, name: str = "quadrotor"):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    (instance,) = Parser(plant).AddModelsFromString(text, "sdf")
    plant.Finalize()
    assert plant.GetModelInstanceName(instance) == name
    return plant, scene_graph, plant.GetBodyByName("body", instance)


@pytest.mark.parametrize("preset", PRESETS, ids=PRESETS)
def test_drake_reads_back_mass_com_and_inertia(preset: str) -> None:
    airframe = Airframe.preset(preset)
    _, _, body = _parse(airframe.to_sdf())
    inertia = body.default_spatial_inertia()
    mp = airframe.mass_properties
    assert inertia.get_mass() == pytest.approx(mp.mass_kg, rel=1e-9)
    np.testing.assert_allclose(inertia.get_com(), mp.com, atol=1e-9)
    about_com = inertia.Shift(inertia.get_com()).CalcRotationalInertia().CopyToFullMatrix3()
    np.testing.assert_allclose(about_com, mp.inertia, rtol=1e-7, atol=1e-10)


@pytest.mark.parametrize("preset", PRESETS, ids=PRESETS)
def test_one_visual_and_collision_per_drawn_component_instance(preset: str) -> None:
    airframe = Airframe.preset(preset)
    plant, scene_graph, body = _parse(airframe.to_sdf())
    inspector: SceneGraph = scene_graph.model_inspector()
    frame = plant.GetBodyFrameIdOrThrow(body.index())
    n_drawn = sum(c.count for c in airframe.components if c.visual)
    has_prop = any(c.name == "propeller" for c in airframe.components)
    expected = n_drawn + (0 if has_prop else 4)  # discs are added when the BOM has no propeller line
    visuals = inspector.GetGeometries(frame, Role.kIllustration)
    collisions = inspector.GetGeometries(frame, Role.kProximity)
    assert len(visuals) == expected
    assert len(collisions) == expected
    discs = [
        g for g in visuals if "propeller" in inspector.GetName(g) and "screw" not in inspector.GetName(g)
    ]
    assert len(discs) == 4
    for g in discs:
        shape = inspector.GetShape(g)
        assert isinstance(shape, Cylinder)
        assert shape.radius() == pytest.approx(0.5 * airframe.propulsion.prop_diameter_m)
        # The disc sits at a rotor hub position.
        p = inspector.GetPoseInFrame(g).translation()
        assert np.min(np.linalg.norm(airframe.rotor_positions_m - p, axis=1)) < 0.05


def test_model_name_and_no_collision_option() -> None:
    airframe = Airframe.preset("seed")
    plant, scene_graph, body = _parse(
        airframe_to_sdf(airframe, model_name="drone_7", collision=False), "drone_7"
    )
    frame = plant.GetBodyFrameIdOrThrow(body.index())
    assert scene_graph.model_inspector().GetGeometries(frame, Role.kProximity) == []


def test_cli_prints_parseable_sdf() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "sdf", "--airframe", "quad_sim"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    _, _, body = _parse(out)
    assert body.default_mass() == pytest.approx(Airframe.preset("quad_sim").mass_kg)


def test_cli_bad_airframe_is_one_line_exit_2(tmp_path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "sdf", "--airframe", str(tmp_path / "missing.toml")],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "airframe" in lines[0]
