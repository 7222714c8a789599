"""meshcat: the live view draws the swarm in a real (headless) browser, and the replay opens without a server."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from browser import chromium, colourful_fraction, screenshot

from swarm import delivery_v0

SMALL = Path(__file__).parent / "scenarios" / "small.toml"

needs_browser = pytest.mark.skipif(chromium() is None, reason="headless Chromium is installed by .ci/run")


@pytest.fixture(scope="module")
def flown_env():
    env = delivery_v0.parallel_env(
        scenario=SMALL, action_mode="velocity", render_mode="human", max_duration_s=3.0
    )
    env.reset(seed=0)
    for _ in range(10):
        env.step({a: np.array([1.0, 0.0, 1.0, 0.0], dtype=np.float32) for a in env.agents})
    yield env
    env.close()


@needs_browser
@pytest.mark.serial
def test_live_meshcat_page_draws_the_scene(flown_env, tmp_path):
    url = flown_env.unwrapped._renderer.url
    assert url.startswith("http://")
    # the live page loads the scene over a websocket after the page itself: on a loaded machine give it longer
    fractions = []
    for k, wait_ms in enumerate((6000, 12000, 24000)):
        img = screenshot(url, tmp_path / f"live{k}.png", tmp_path / f"profile{k}", wait_ms=wait_ms)
        fractions.append(colourful_fraction(img))
        if fractions[-1] > 0.1:
            break
    # the red tower, the ground, the drones and the request markers: far from meshcat's grey background
    assert fractions[-1] > 0.1, fractions


@needs_browser
def test_replay_html_opens_without_a_server(flown_env, tmp_path):
    html = flown_env.unwrapped._renderer.replay_html()
    assert "<html" in html.lower() and "animation" in html.lower()
    page = tmp_path / "replay.html"
    page.write_text(html)
    flown_env.close()  # the server is gone: the page must stand alone
    img = screenshot(page.as_uri(), tmp_path / "replay.png", tmp_path / "profile2")
    assert colourful_fraction(img) > 0.1, colourful_fraction(img)


def test_rgb_array_frames_show_drones_moving():
    env = delivery_v0.parallel_env(
        scenario=SMALL, action_mode="velocity", render_mode="rgb_array", max_duration_s=3.0
    )
    env.reset(seed=0)
    first = env.render().copy()
    for _ in range(15):
        env.step({a: np.array([2.0, 0.0, 1.0, 0.0], dtype=np.float32) for a in env.agents})
    last = env.render()
    assert first.shape == last.shape == (480, 480, 3) and last.dtype == np.uint8
    assert np.count_nonzero(np.any(first != last, axis=2)) > 20  # the drones and their trails moved
