"""Headless Chromium for the tests that look at pages (meshcat live view, replay, reports)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np

FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--use-gl=angle",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def screenshot(
    url: str, out_png: Path, profile_dir: Path, *, size=(800, 600), wait_ms: int = 6000
) -> np.ndarray:
    """Load ``url`` in headless Chromium (software WebGL) and return the screenshot as an RGB array."""
    import cv2

    browser = chromium()
    if browser is None:
        raise RuntimeError("headless Chromium is needed: apt-get install chromium (.ci/run does)")
    subprocess.run(
        [browser, *FLAGS, f"--user-data-dir={profile_dir}", f"--window-size={size[0]},{size[1]}",
         f"--timeout={wait_ms}", f"--screenshot={out_png}", url],
        capture_output=True, timeout=180, check=True,
    )  # fmt: skip
    img = cv2.imread(str(out_png))
    assert img is not None, f"no screenshot written for {url}"
    return img[:, :, ::-1]


def colourful_fraction(img: np.ndarray) -> float:
    """Fraction of pixels far from grey (meshcat's background and grid are grey; the scene is coloured)."""
    rgb = img.astype(float)
    return float(np.mean(rgb.max(axis=2) - rgb.min(axis=2) > 20))
