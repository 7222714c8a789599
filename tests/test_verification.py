"""Stability verification: Drake linearisation parity, unstable controllers caught, swarm verify, HTML report."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from swarm.agents import control as law
from swarm.cli import main
from swarm.world.airframe import Airframe
from verification import linearise as lin
from verification import stability as stab

PRESETS = ["seed", "quad_sim"]


@pytest.mark.parametrize("name", PRESETS, ids=PRESETS)
def test_closed_loop_stable_and_drake_equals_finite_differences(name):
    af = Airframe.preset(name)
    g = law.ControlGains.preset(name)
    ev_drake = np.linalg.eigvals(lin.drake_closed_loop(af, g))
    ev_fd = np.linalg.eigvals(lin.finite_difference_closed_loop(af, g))
    assert ev_drake.size == 24
    assert ev_drake.real.max() < 0
    assert lin.eigenvalue_mismatch(ev_drake, ev_fd) < 1e-6
    loop = lin.sampled_data_closed_loop(lin.drake_plant(af), af, g)
    assert np.abs(np.linalg.eigvals(loop.A)).max() < 1


def _flipped_kd(tmp_path: Path) -> Path:
    g = law.ControlGains.preset("quad_sim")
    bad = g.replace(
        name="flipped",
        roll=law.LoopGains(g.roll.kp, g.roll.ki, -g.roll.kd),
        pitch=law.LoopGains(g.pitch.kp, g.pitch.ki, -g.pitch.kd),
    )
    path = tmp_path / "flipped.toml"
    path.write_text(bad.to_toml())
    return path


def test_sign_flipped_attitude_derivative_is_unstable_and_verify_exits_1(tmp_path, capsys):
    gains = law.ControlGains.from_file(_flipped_kd(tmp_path))
    assert np.linalg.eigvals(lin.drake_closed_loop(Airframe.preset("quad_sim"), gains)).real.max() > 0
    code = main(
        [
            "verify",
            "--airframe",
            "quad_sim",
            "--gains-file",
            str(tmp_path / "flipped.toml"),
            "--no-roa",
            "--out",
            str(tmp_path / "out"),
        ]
    )
    assert code == 1
    printed = capsys.readouterr().out
    assert "FAIL  continuous-time closed loop stable" in printed
    doc = json.loads((tmp_path / "out" / "verification.json").read_text())
    assert doc["stable"] is False and doc["passed"] is False


@pytest.mark.parametrize(
    ("name", "factor"), [("quad_sim", 4.0), ("seed", 5.0)], ids=["quad_sim_x4", "seed_x5"]
)
def test_gains_too_high_for_the_sampled_loop_fail_it(name, factor):
    """Gains the continuous-time loop tolerates but the 100 Hz digital loop does not."""
    af = Airframe.preset(name)
    hot = law.ControlGains.preset(name).scaled(factor)
    plant = lin.drake_plant(af)
    assert np.linalg.eigvals(lin.continuous_loop(plant, af, hot).A).real.max() < 0
    assert np.abs(np.linalg.eigvals(lin.sampled_data_closed_loop(plant, af, hot).A)).max() > 1


def test_gains_too_high_make_verify_exit_1(tmp_path, capsys):
    code = main(["verify", "--airframe", "quad_sim", "--gain-scale", "4", "--no-roa", "--out", str(tmp_path)])
    assert code == 1
    printed = capsys.readouterr().out
    assert "FAIL  sampled-data closed loop stable" in printed
    assert "PASS  continuous-time closed loop stable" in printed


def test_bad_gain_scale_is_an_input_error(tmp_path, capsys):
    assert main(["verify", "--gain-scale", "-1", "--out", str(tmp_path)]) == 2
    assert "--gain-scale: must be a positive number" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_margins_of_a_known_loop():
    """L(s) = k / (s (s + 1)^2): phase crossover at 1 rad/s with |L| = k / 2, so GM = 20 log10(2 / k)."""
    k = 0.5
    om = np.logspace(-3, 2, 20000)
    s = 1j * om
    lw = k / (s * (s + 1) ** 2)
    m = stab.margins_of("test", om, lw)
    # phase crossover at w = 1 where |L| = k / 2: GM = 20 log10(2 / k)
    assert abs(m.gain_margin_db - 20 * np.log10(2 / k)) < 0.01
    assert abs(m.gain_margin_freq_rad_s - 1.0) < 1e-3
    wc = om[np.argmin(np.abs(np.abs(lw) - 1))]
    pm = 180 + np.degrees(-np.pi / 2 - 2 * np.arctan(wc))
    assert abs(m.phase_margin_deg - pm) < 0.1
    assert abs(m.delay_margin_s - np.radians(pm) / wc) < 0.01


def test_lyapunov_detects_an_unstable_matrix():
    assert stab.lyapunov(np.array([[-1.0, 2.0], [0.0, -3.0]]))["positive_definite"]
    assert not stab.lyapunov(np.array([[0.5, 0.0], [0.0, -3.0]]))["positive_definite"]


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def test_swarm_verify_quad_sim_published_gains_and_its_html_shows_the_figures(tmp_path, capsys):
    """Reference [7]'s published gains with its position-loop structure: stable (continuous and 100 Hz), inner
    loops within the margin targets, the position loops stable but short of the 45 deg phase target (verify
    exits 1 on exactly those two checks)."""
    out = tmp_path / "report"
    assert main(["verify", "--airframe", "quad_sim", "--out", str(out)]) == 1
    doc = json.loads((out / "verification.json").read_text())
    assert doc["stable"] is True and doc["passed"] is False
    assert doc["continuous"]["max_real"] < 0 and doc["discrete"]["max_magnitude"] < 1
    printed = capsys.readouterr().out
    failed = sorted(line.split(":")[0] for line in printed.splitlines() if line.startswith("FAIL  "))
    assert failed == ["FAIL  margins x position (pitch command)", "FAIL  margins y position (roll command)"]
    assert len(doc["continuous"]["eigenvalues"]) == 24
    assert {m["loop"] for m in doc["margins"]} == set(lin.BREAK_POINTS)
    assert all(m["gain_margin_db"] >= 6 for m in doc["margins"])
    for m in doc["margins"]:
        if "position" in m["loop"]:
            assert 20.0 < m["phase_margin_deg"] < 45.0  # measured 25.2 deg
        else:
            assert m["phase_margin_deg"] >= 45.0
    assert doc["region_of_attraction"]["estimate_deg"] >= 12
    rows = doc["requirements"]
    assert rows and all({"name", "value", "limit", "pass"} <= set(r) for r in rows)
    assert "LQR" in (out / "report.md").read_text()
    browser = _chromium()
    if browser is None:
        pytest.skip("chromium not installed (.ci/run installs it)")
    probe = tmp_path / "probe.html"
    html_text = (out / "report.html").read_text()
    script = (
        "<script>window.addEventListener('load',()=>{const imgs=[...document.images];"
        "document.body.setAttribute('data-imgs',imgs.length);"
        "document.body.setAttribute('data-broken',imgs.filter(i=>!(i.complete&&i.naturalWidth>0)).length);});</script>"
    )
    probe.write_text(html_text.replace("</body>", script + "</body>"))
    dom = subprocess.run(
        [
            browser,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
            f"--user-data-dir={tmp_path / 'chrome'}",
            "--virtual-time-budget=5000",
            "--dump-dom",
            probe.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    assert 'data-imgs="3"' in dom, dom[:300]
    assert 'data-broken="0"' in dom
