"""``mhtrack simulate``: render a scenario and write its output folder.

::

    DIR/scenario.toml            copy of the scenario
    DIR/calibration/<cam>.yml    OpenCV FileStorage, as mhtrack.camera.load_calibration reads it
    DIR/<cam>/000000.png ...     8-bit BGR PNG per frame (lossless; cv2.imread reads it)
    DIR/gt.csv                   frame,id,x,y,z: footprint centre of every present target (m, z = 0)
    DIR/lighting.csv             frame,camera,intensity,label (true intensity, class from it)
    DIR/masks/<cam>/000000.png   only with masks=True: 1 + index of the target seen at a pixel, else 0
"""

from __future__ import annotations

import shutil
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2

from mhtrack.camera import save_calibration
from mhtrack.progress import Progress
from mhtrack.simulator.render import Renderer, SimulatorError, lighting_label
from mhtrack.simulator.scenario import Scenario

# Lossless and fast: camera noise defeats LZ matching, so Huffman coding of the SUB-filtered rows
# is smaller and 2.3x quicker than zlib level 1 (measured: 11 vs 25 ms per noisy 752x480 frame).
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
if hasattr(cv2, "IMWRITE_PNG_FILTER"):  # OpenCV >= 4.11
    PNG_PARAMS += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]


def _prepare(out: Path, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise SimulatorError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not (out / "scenario.toml").is_file():
            raise SimulatorError(f"{out}: folder is not empty and holds no simulator output; choose another")
        if not overwrite:
            raise SimulatorError(f"{out}: holds an earlier simulation; pass --overwrite to replace it")
        shutil.rmtree(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SimulatorError(f"{out}: cannot create the output folder ({exc.strerror})") from None


def _imwrite(path: Path, image) -> None:
    if not cv2.imwrite(str(path), image, PNG_PARAMS):
        raise SimulatorError(f"{path}: cannot write the image")


def simulate(scenario: Scenario, out: str | Path, frames: int | None = None, *, masks: bool = False,
             overwrite: bool = False, progress: bool = True) -> Path:
    """Render ``frames`` frames (default: the scenario's) of ``scenario`` into the folder ``out``."""
    out = Path(out)
    n_frames = scenario.scenario.frames if frames is None else int(frames)
    if n_frames < 1:
        raise SimulatorError(f"--frames must be at least 1, got {n_frames}")
    _prepare(out, overwrite)
    cameras = scenario.calibrated_cameras()
    (out / "scenario.toml").write_text(scenario.source_text, encoding="utf-8")
    for cam in cameras:
        save_calibration(cam, out / "calibration" / f"{cam.name}.yml")
        (out / cam.name).mkdir()
        if masks:
            (out / "masks" / cam.name).mkdir(parents=True)
    bar = Progress(n_frames, f"simulate {scenario.scenario.name}", enabled=progress)
    with Renderer(scenario) as renderer, ThreadPoolExecutor(max_workers=2) as pool, \
            open(out / "gt.csv", "w", encoding="utf-8") as gt, \
            open(out / "lighting.csv", "w", encoding="utf-8") as light:
        gt.write("frame,id,x,y,z\n")
        light.write("frame,camera,intensity,label\n")
        pending = []
        for frame in range(n_frames):
            fs = renderer.render(frame, labels=masks)
            for m, cam in enumerate(cameras):
                pending.append(pool.submit(_imwrite, out / cam.name / f"{frame:06d}.png", fs.images[m]))
                if masks:
                    pending.append(pool.submit(_imwrite, out / "masks" / cam.name / f"{frame:06d}.png",
                                               fs.labels[m]))
                light.write(f"{frame},{cam.name},{fs.intensity[m]:.5f},{lighting_label(fs.intensity[m])}\n")
            for t in scenario.targets:
                p = t.position(frame)
                if p is not None:
                    gt.write(f"{frame},{t.id},{p[0]:.6f},{p[1]:.6f},0.000000\n")
            # PNG encoding runs beside the next render; wait once a few frames are queued.
            while len(pending) > 4 * len(cameras):
                pending.pop(0).result()
            bar.update()
        for f in pending:
            f.result()
    bar.close()
    return out
