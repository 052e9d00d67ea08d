"""Training images for the lighting classifier (§4.5.2): the lab under many light levels, clothing
colours, camera placements and gains, each image labelled insufficient / good / saturated from its
true intensity (:func:`mhtrack.simulator.render.lighting_label`).

Classes are balanced by construction: the true intensity (mean noise-free V before clipping) is
linear in the light level times the camera gain, so one noise-free render per scene gives each
camera's intensity at unit level, and the level and gains are then chosen to hit an intensity
drawn uniformly from a class's range. The label written is computed from the final render.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mhtrack.progress import Progress
from mhtrack.simulator.render import (INSUFFICIENT_BELOW, LIGHTING_LABELS, SATURATED_ABOVE, Renderer,
                                      SimulatorError, create_context, lighting_label)
from mhtrack.simulator.scenario import from_dict
from mhtrack.simulator.writer import _imwrite, _prepare

CLASS_RANGES = {"insufficient": (0.01, INSUFFICIENT_BELOW), "good": (INSUFFICIENT_BELOW, SATURATED_ABOVE),
                "saturated": (SATURATED_ABOVE, 1.6)}
CAMERAS_PER_SCENE = 4
GAIN_RANGE = (0.25, 4.0)


def _random_scene(rng: np.random.Generator, index: int, resolution):
    sx, sy, sz = rng.uniform(4.0, 8.0), rng.uniform(4.0, 8.0), rng.uniform(2.6, 3.4)
    lights = [{"position": [float(rng.uniform(0.5, sx - 0.5)), float(rng.uniform(0.5, sy - 0.5)), sz - 0.05],
               "schedule": [[0, float(rng.uniform(0.2, 1.0))]]} for _ in range(int(rng.integers(1, 7)))]
    targets = []
    for i in range(int(rng.integers(0, 6))):
        shirt = rng.integers(0, 256, 3)
        trousers = rng.integers(0, 256, 3) if rng.random() < 0.5 else rng.integers(10, 90, 3)
        x, y = rng.uniform(0.5, sx - 0.5), rng.uniform(0.5, sy - 0.5)
        targets.append({"id": i + 1, "shirt": shirt.tolist(), "trousers": trousers.tolist(),
                        "skin": (np.array([200, 160, 130]) * rng.uniform(0.45, 1.15)).clip(0, 255).astype(int).tolist(),
                        "height": float(rng.uniform(1.5, 1.95)),
                        "path": [[0, float(x), float(y)],
                                 [10, float(np.clip(x + rng.normal(0, 0.3), 0.1, sx - 0.1)),
                                  float(np.clip(y + rng.normal(0, 0.3), 0.1, sy - 0.1))]]})
    data = {"scenario": {"name": f"lighting_{index}", "frames": 1, "seed": int(rng.integers(0, 2**31))},
            "room": {"size": [sx, sy, sz], "tracking_area": [0.5, 0.5, sx - 0.5, sy - 0.5],
                     "ambient": float(rng.uniform(0.02, 0.2)), "furniture": bool(rng.random() < 0.8)},
            "camera": [], "light": lights, "target": targets}
    for m in range(CAMERAS_PER_SCENE):
        corner = [(0.1, 0.1), (sx - 0.1, 0.1), (sx - 0.1, sy - 0.1), (0.1, sy - 0.1)][m]
        pos = [corner[0], corner[1], sz - rng.uniform(0.05, 0.5)]
        look = [rng.uniform(0.3, 0.7) * sx, rng.uniform(0.3, 0.7) * sy, rng.uniform(0.0, 1.2)]
        data["camera"].append({"name": f"cam{m}", "resolution": list(resolution), "position": pos,
                               "look_at": look, "hfov_deg": float(rng.uniform(60, 95))})
    return from_dict(data, f"lighting scene {index}")


def generate_lighting_images(out: str | Path, count: int, seed: int = 0, resolution=(376, 240), *,
                             overwrite: bool = False, progress: bool = True) -> Path:
    """Write ``count`` labelled images to ``out``: ``images/000000.png`` ... (8-bit BGR) and
    ``labels.csv`` with ``file,label,intensity,light_scale,gain,noise_gain``."""
    if count < 1:
        raise SimulatorError(f"--count must be at least 1, got {count}")
    w, h = int(resolution[0]), int(resolution[1])
    if not (8 <= w <= 8192 and 8 <= h <= 8192):
        raise SimulatorError(f"--resolution must lie in 8..8192 pixels, got {w} x {h}")
    out = Path(out)
    _prepare(out, overwrite)
    (out / "scenario.toml").write_text(f"# lighting training images: count = {count}, seed = {seed}, "
                                       f"resolution = [{w}, {h}]\n", encoding="utf-8")
    (out / "images").mkdir()
    rng = np.random.default_rng(seed)
    ctx = create_context()
    bar = Progress(count, "simulate-lighting", unit="images", enabled=progress)
    written = 0
    try:
        with open(out / "labels.csv", "w", encoding="utf-8") as labels:
            labels.write("file,label,intensity,light_scale,gain,noise_gain\n")
            scene = 0
            while written < count:
                sc = _random_scene(rng, scene, (w, h))
                scene += 1
                cams = sc.calibrated_cameras()
                with Renderer(sc, cams, ctx=ctx) as renderer:
                    unit = renderer.render(0, noise_gain=0.0).intensity
                    for _ in range(3):  # three light levels per scene
                        wanted = [rng.uniform(*CLASS_RANGES[LIGHTING_LABELS[rng.integers(3)]])
                                  for _ in cams]
                        ratio = np.asarray(wanted) / np.maximum(unit, 1e-6)
                        scale = float(np.exp(np.mean(np.log(ratio))))
                        gains = np.clip(ratio / scale, *GAIN_RANGE)
                        noise = float(rng.uniform(0.5, 2.0))
                        fs = renderer.render(0, light_scale=scale, ambient=sc.room.ambient * scale,
                                             gains=gains.tolist(), noise_gain=noise)
                        for m in range(len(cams)):
                            if written == count:
                                break
                            name = f"images/{written:06d}.png"
                            _imwrite(out / name, fs.images[m])
                            labels.write(f"{name},{lighting_label(fs.intensity[m])},{fs.intensity[m]:.5f},"
                                         f"{scale:.5f},{gains[m]:.5f},{noise:.3f}\n")
                            written += 1
                            bar.update()
    finally:
        ctx.release()
    bar.close()
    return out
