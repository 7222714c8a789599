"""The camera in the loop: the facade approach closes on a wall on the Canny wall distance of rendered frames."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from swarm.agents import facade_approach as fa
from swarm.errors import SwarmInputError
from swarm.scenario import Scenario
from swarm.world.camera import WallScene, drone_camera, render_frame

SHORT = Path(__file__).parent / "scenarios" / "facade_short.toml"
SHIPPED = Path(__file__).resolve().parents[1] / "swarm" / "scenarios" / "facade_delivery.toml"


# ----- the behaviour on its own -----------------------------------------------------------------------
def test_closing_is_saturated_and_releases_only_when_settled_and_slow():
    p = fa.FacadeApproach(standoff_m=1.0, tolerance_m=0.1, max_step_m=0.3, settle_frames=3, smoothing=1.0)
    s = fa.start(0.0)
    s = fa.update(s, p, 3.0, 0.0, 0.0)  # wall at +3 m: the setpoint leads by the saturation only
    assert s.phase == "closing" and s.setpoint_m == pytest.approx(0.3) and s.wall_m == pytest.approx(3.0)
    s = fa.update(s, p, 1.2, 1.8, 0.1)  # 0.2 m short of the target: the setpoint goes straight there
    assert s.setpoint_m == pytest.approx(2.0)
    for _ in range(3):  # in the band but too fast: no release
        s = fa.update(s, p, 1.02, 1.98, 0.5)
    assert s.phase == "closing" and s.settled == 0
    for k in range(3):
        s = fa.update(s, p, 1.02, 1.98, 0.05)
        assert s.phase == ("released" if k == 2 else "closing")
    assert fa.update(s, p, 5.0, 0.0, 0.0) is s  # a released approach stays released


def test_no_valid_estimate_holds_then_aborts():
    p = fa.FacadeApproach(standoff_m=1.0, max_lost_frames=4)
    s = fa.update(fa.start(0.0), p, 3.0, 0.0, 0.0)
    assert s.setpoint_m > 0.0
    s = fa.update(s, p, None, 0.1, 0.2)
    assert s.phase == "holding" and s.setpoint_m == pytest.approx(0.1)  # stops where it is, goes no closer
    s = fa.update(s, p, 2.0, 0.2, 0.2)  # wall at 2.2 m: 0.8 m from the estimate at 3.0 m: an outlier, gated
    assert s.phase == "holding" and s.lost == 2
    s = fa.update(fa.update(s, p, None, 0.2, 0.0), p, math.nan, 0.2, 0.0)
    assert s.phase == "aborted" and s.done


@pytest.mark.parametrize("d_m,h_m", [(1.0, 0.8), (2.0, 0.8), (3.0, 1.2)])
def test_measured_standoff_on_rendered_frames(d_m, h_m):
    """measure_standoff on a Drake frame of a wall, from the drone camera's mount: body-to-wall within 4 %."""
    cam = drone_camera(160, 120, math.radians(75.0))
    rgb, _ = render_frame(WallScene(d_m, h_m, wall_rgba=(0.3, 0.28, 0.32, 1.0)), cam)
    mx, _, mz = (
        cam.mount_xyz_m
    )  # render_frame puts the optical centre at (0, 0, h): the body is behind, above
    got = fa.measure_standoff(rgb, cam, h_m - mz, 0.0, fa.FacadeApproach())
    assert got is not None and abs(got - (d_m + mx)) / (d_m + mx) < 0.04, got


def test_bad_behaviour_parameters():
    with pytest.raises(SwarmInputError, match="facade_approach.standoff_m"):
        fa.FacadeApproach(standoff_m=0.0)
    with pytest.raises(SwarmInputError, match="facade_approach.smoothing"):
        fa.FacadeApproach(smoothing=1.5)


# ----- the scenario's wall-mounted requests ---------------------------------------------------------------
def _with(**request):
    data = Scenario.from_file(SHORT).to_dict()
    data["requests"][0].update(request)
    return data


@pytest.mark.parametrize(
    "change,field,words",
    [
        ({"wall_standoff_m": 5.0}, "requests[0].wall_standoff_m", "outside the range [0.5, 3]"),
        ({"wall_standoff_m": 0.5}, "requests[0].wall_standoff_m", "rotors"),
        ({"wall_height_m": 2.0}, "requests[0].wall_standoff_m", "cannot see the wall's foot"),
        ({"position_m": [12.0, 15.0]}, "requests[0].position_m", "on no building face"),
        ({"position_m": [18.0, 5.5]}, "requests[0].position_m", "on no building face"),  # 0.5 m from the end
    ],
)
def test_bad_wall_request_is_refused_with_one_line(change, field, words):
    with pytest.raises(SwarmInputError) as e:
        Scenario.from_dict(_with(**change))
    msg = str(e.value)
    assert msg.startswith(field + ":") and words in msg and "\n" not in msg


def test_wall_request_needs_the_camera():
    data = _with()
    data["camera"]["enabled"] = False
    with pytest.raises(SwarmInputError, match=r"requests\[0\].wall_standoff_m: .*camera.*enabled = true"):
        Scenario.from_dict(data)


def test_shipped_scenario_has_a_wall_request_with_the_camera_on():
    sc = Scenario.from_file(SHIPPED)
    walls = [r for r in sc.requests if r.wall_mounted]
    assert sc.camera.enabled and walls and not sc.camera.in_observations
    p = fa.wall_points(sc)[walls[0].name]
    assert p.into_wall == pytest.approx([1.0, 0.0])  # the office's west face
    assert p.true_standoff_m(p.approach_point()[:2]) == pytest.approx(
        walls[0].wall_standoff_m + fa.APPROACH_EXTRA_M
    )


# ----- a seeded flight on rendered frames ------------------------------------------------------------------
@pytest.fixture(scope="module")
def flight():
    from swarm.env.delivery import DeliveryEnv
    from swarm.missions import MissionLog, _record

    env = DeliveryEnv(SHORT)
    obs, _ = env.reset(seed=3)
    log = MissionLog([], [], [], [], [])
    p = env.facade.points["box"]
    hover = np.array([*p.approach_point(2.0), p.yaw_rad], dtype=np.float32)  # 1 m beyond the standoff
    for _ in range(30):  # take off to the box's height, 2 m out
        obs, *_ = env.step({"drone_0": hover})
    rendered_before = env.camera_frames()[0]
    env.approach_facade("drone_0", "box")
    steps = 0
    while env.facade.active and steps < 120:
        obs, *_ = env.step({"drone_0": hover})  # the pilot's waypoint: the env flies the behaviour instead
        _record(env, log)
        steps += 1
    env.mission_log = log
    return env, obs, rendered_before


@pytest.mark.slow
def test_flight_reaches_the_standoff_and_serves_the_box(flight):
    env, obs, rendered_before = flight
    (rec,) = env.facade.summary()
    assert rec["outcome"] == "served", rec
    assert not env.board.get("box").open and env.status.deliveries[0] == 1 and env.status.cargo[0] == {}
    assert abs(rec["release_true_m"] - 1.0) <= 0.15  # tolerance 0.1 m on the measurement, + its error
    assert abs(rec["release_measured_m"] - 1.0) <= 0.1
    assert rec["release_lateral_m"] < 0.2
    assert rec["finished_s"] - rec["started_s"] < 8.0  # 1 m at a saturated pace, not a crawl


@pytest.mark.slow
def test_flight_measured_distance_against_the_truth(flight):
    env, _, _ = flight
    rows = np.array([(m, t) for _, _, _, m, t, _ in env.facade.frames])
    valid = np.isfinite(rows[:, 0])
    assert valid.mean() >= 0.8  # most frames give an estimate
    err = rows[valid, 0] - rows[valid, 1]
    assert np.sqrt(np.mean(err**2)) < 0.06 and np.max(np.abs(err) / rows[valid, 1]) < 0.08, err


@pytest.mark.slow
def test_camera_renders_only_while_approaching(flight):
    env, obs, rendered_before = flight
    assert rendered_before == 0  # off the approach no frame is rendered
    assert env.camera_frames()[0] == len(env.facade.frames) > 8  # one per behaviour frame, at 5 Hz
    t = np.array([f[0] for f in env.facade.frames])
    assert np.diff(t) == pytest.approx(0.2)
    assert isinstance(obs["drone_0"], np.ndarray)  # in_observations = false: the vector only, no frame


@pytest.mark.slow
def test_flight_is_in_the_mission_summary_and_plots(flight, tmp_path):
    from swarm.missions import summarize, write_outputs

    env, _, _ = flight
    summary = summarize(env, None, env.mission_log, 1.0)
    (rec,) = summary["facade_approaches"]
    assert rec["outcome"] == "served" and rec["valid_frames"] >= 8 and rec["rms_error_m"] < 0.06
    cam = summary["camera"]
    assert cam["frames_rendered"] == rec["frames"] and cam["render_wall_s_per_frame"] > 0
    written = {p.name for p in write_outputs(tmp_path, env, env.mission_log, summary, replay=False)}
    assert "wall_distance.png" in written and (tmp_path / "wall_distance.png").stat().st_size > 10_000


def test_frames_in_the_observations_come_from_the_render_scene():
    """in_observations = true: each observation carries the drone's frame; it shows the ground and the sky."""
    from swarm.env.delivery import DeliveryEnv

    sc = Scenario.from_file(SHORT).with_overrides({"camera.in_observations": True})
    env = DeliveryEnv(sc)
    obs, _ = env.reset(seed=3)
    img = obs["drone_0"]["image"]
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    assert env.observation_space("drone_0")["image"].contains(img)
    grey = img.astype(float).mean(axis=2)
    assert grey[:10].mean() != pytest.approx(grey[-10:].mean(), abs=5.0)  # the wall above, the ground below


def test_env_refuses_wall_requests_with_the_camera_switched_off():
    from swarm.env.delivery import DeliveryEnv

    env = DeliveryEnv(SHORT, camera=False)
    with pytest.raises(SwarmInputError, match=r"^camera: the scenario's wall-mounted requests \['box'\]"):
        env.reset(seed=0)
