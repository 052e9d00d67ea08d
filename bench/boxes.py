"""A source folder without the simulator: each target a filled box walking a circle, drawn with
OpenCV into two cameras' image sequences. The server tests check positions against
:func:`fake_position`; ``python -m bench stress`` tracks such a scene live."""

from __future__ import annotations

import math

import numpy as np


def fake_position(target_id: int, frame: int, fps: float, omega: float = 0.5) -> tuple[float, float, float]:
    """Target ``target_id`` walks a circle of radius 1 m around (3, 3) at ``omega`` rad/s (m)."""
    a = omega * frame / fps + target_id * 2 * math.pi / 5
    return (3.0 + math.cos(a), 3.0 + math.sin(a), 0.0)


def make_scene(folder, frames, fps=25.0, n_targets=3, size=(160, 120), box_size=(0.2, 0.3, 1.8)):
    """A simulator-style output folder: calibration/<camera>.yml, <camera>/%06d.png with every
    target's box (m) filled in its own grey level, scenario.toml with the frame rate (frames per
    second); ``size``: width, height in pixels. Returns the cameras."""
    import cv2

    from mhtrack.camera import Camera, save_calibration
    from mhtrack.ops.project import box_corners
    folder.mkdir(parents=True, exist_ok=True)
    cams = [Camera.look_at("cam0", (0.2, 0.2, 2.8), (3.0, 3.0, 0.9), size, 80.0),
            Camera.look_at("cam1", (5.8, 0.3, 2.8), (3.0, 3.0, 0.9), size, 80.0)]
    (folder / "calibration").mkdir(exist_ok=True)
    for cam in cams:
        save_calibration(cam, folder / "calibration" / f"{cam.name}.yml")
        (folder / cam.name).mkdir(exist_ok=True)
        for f in range(frames):
            img = np.full((size[1], size[0], 3), 90, np.uint8)
            for i in range(1, n_targets + 1):
                px, _ = cam.project(box_corners(np.array([fake_position(i, f, fps)]), box_size)[0])
                hull = cv2.convexHull(np.round(px).astype(np.int32))
                cv2.fillConvexPoly(img, hull, (40 * i % 255, 200, 255 - 50 * i))
            cv2.imwrite(str(folder / cam.name / f"{f:06d}.png"), img)
    (folder / "scenario.toml").write_text(f'[scenario]\nname = "fake"\nframes = {frames}\nfps = {fps}\n')
    return cams
