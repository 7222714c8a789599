"""Figure 16 of the paper: a rendered camera frame and its Canny edge stages, plus the wall distance.

The frame comes from :func:`swarm.world.camera.render_frame` (Drake ``RgbdSensor`` + ``RenderEngineVtk``): a
wall with a door and windows over a ground plane, seen by the drone's forward camera.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from swarm.io import save_figure, write_json

#: Canny parameters of the figure and of the drones' wall-distance estimate.
SIGMA, LOW, HIGH = 1.4, 20.0, 50.0


def write_figures(out_dir: Path, *, airframe: str = "seed", seed: int = 0) -> list[Path]:
    """Write ``fig16_canny.png`` and ``fig16_canny.json`` (wall distance and cv2 agreement) to ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from swarm.agents.vision import canny_cv2, canny_stages, edge_f1, floor_boundary_row, wall_distance
    from swarm.world.camera import CameraConfig, WallScene, render_frame

    out_dir = Path(out_dir)
    cam = CameraConfig(width=320, height=240, mount_pitch_rad=0.15)
    scene = WallScene(wall_distance_m=3.0, camera_height_m=1.0)
    rgb, _ = render_frame(scene, cam)
    st = canny_stages(rgb, SIGMA, LOW, HIGH)
    fast = canny_cv2(rgb, SIGMA, LOW, HIGH)
    dist = wall_distance(
        st.edges,
        camera_height_m=scene.camera_height_m,
        focal_px=cam.focal_px,
        c_y=cam.center_px[1],
        pitch_rad=cam.mount_pitch_rad,
    )
    v_b = floor_boundary_row(st.edges)

    double = np.zeros((*st.strong.shape, 3))
    double[st.strong] = (1.0, 1.0, 1.0)
    double[st.weak] = (0.9, 0.4, 0.1)
    panels = [
        ("rendered frame (Drake RgbdSensor, VTK)", rgb, None),
        ("1. Gaussian smoothing (eq. 2-3)", st.smoothed, "gray"),
        ("2. gradient magnitude M (eq. 4)", st.magnitude, "magma"),
        ("2. gradient direction θ (eq. 5)", np.where(st.magnitude > LOW, st.direction, np.nan), "twilight"),
        (f"3. thresholded M_T, T={LOW:g} (eq. 6)", st.thresholded, "magma"),
        ("4. non-maximum suppression", st.nms, "gray"),
        (f"5. double threshold (white > {HIGH:g}, orange weak)", double, None),
        ("6. hysteresis: edges", st.edges, "gray"),
    ]
    fig, axes = plt.subplots(2, 4, figsize=(14, 5.6))
    for ax, (title, img, cmap) in zip(axes.ravel(), panels):
        ax.imshow(img, cmap=cmap, interpolation="nearest")
        ax.set_title(title, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    if v_b is not None:
        axes[1, 3].axhline(v_b, color="tab:red", lw=1.0)
    d_txt = "not found" if dist is None else f"{dist:.2f} m"
    fig.suptitle(
        f"Fig 16: Canny edge detection. Wall at {scene.wall_distance_m:g} m, camera {scene.camera_height_m:g} m "
        f"high: estimated {d_txt}; F1 vs cv2.Canny {edge_f1(st.edges, fast):.4f}",
        fontsize=11,
    )
    fig.tight_layout()
    paths = [save_figure(fig, out_dir / "fig16_canny.png", dpi=120)]
    plt.close(fig)
    paths.append(
        write_json(
            out_dir / "fig16_canny.json",
            {
                "sigma": SIGMA,
                "low": LOW,
                "high": HIGH,
                "true_wall_distance_m": scene.wall_distance_m,
                "estimated_wall_distance_m": dist,
                "boundary_row_px": v_b,
                "f1_vs_cv2": edge_f1(st.edges, fast),
                "edge_pixels": int(st.edges.sum()),
            },
        )
    )
    return paths
