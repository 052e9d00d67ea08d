"""``mhtrack detect``: the people that detection finds in each frame set of a source folder, with
no tracking (to judge detection on its own: ``mhtrack evaluate --detections``).

Each frame set goes through the pre-processing (the background model) and the integral images
(:class:`mhtrack.pipeline.FrameProcessor`), then the tracker's candidates over the floor it scans
(:func:`mhtrack.tracking.detection.scan_area`), with no target to hold or exclude: the peaks of
the occupancy map (:func:`mhtrack.tracking.detection.map_peaks`) whose box is filled in enough
views, or with ``detector.occupancy_map = false`` the thesis's floor scan
(:func:`mhtrack.tracking.detection.candidates`). They are written to ``OUT/detections.csv``
(``frame,x,y,score``: metres; the score is the expected number of people within a cell's reach on
the map, the mean fill of the box on the scan; one row per detection after non-maximum
suppression). With ``maps``, ``OUT/maps/NNNNNN.png`` draws each frame set's map (or the scan's
fill) on the floor, its detections circled and the ground truth (where the source has ``gt.csv``)
crossed. There is no light-change handling here: the tracker's engine does that.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import cv2
import numpy as np

from mhtrack.config import Config
from mhtrack.evaluation import read_ground_truth
from mhtrack.progress import Progress
from mhtrack.sources import FolderSource, stack_frames
from mhtrack.tracking.detection import (candidates, filled_peaks, floor_grid, grid_shape, map_peaks, mean_fill,
                                        scan_area, views_to_detect)

MAP_PX_PER_CELL = 6  # the heat maps' pixels per floor cell


def heat_map(occupancy: np.ndarray, shape: tuple[int, int], area, detections, people) -> np.ndarray:
    """A BGR image of the map: (nx, ny) cells of ``occupancy`` (C,) over ``area`` as colours
    (inferno, 0 black to 1 yellow), x to the right and y up as on a floor plan, ``detections``
    (D, 2) circled in cyan and ``people`` (P, 2) crossed in white, metres."""
    nx, ny = shape
    grid = np.asarray(occupancy, np.float64).reshape(nx, ny).T[::-1]  # rows from the far y down
    image = cv2.applyColorMap(np.uint8(np.clip(grid, 0, 1) * 255), cv2.COLORMAP_INFERNO)
    image = cv2.resize(image, (nx * MAP_PX_PER_CELL, ny * MAP_PX_PER_CELL), interpolation=cv2.INTER_NEAREST)
    x0, y0, x1, y1 = area

    def pixel(p):
        return (int(round((p[0] - x0) / (x1 - x0) * image.shape[1])),
                int(round((y1 - p[1]) / (y1 - y0) * image.shape[0])))

    for p in people:
        u, v = pixel(p)
        cv2.drawMarker(image, (u, v), (255, 255, 255), cv2.MARKER_CROSS, 2 * MAP_PX_PER_CELL, 1)
    for p in detections:
        cv2.circle(image, pixel(p), 2 * MAP_PX_PER_CELL, (255, 255, 0), 1)
    return image


def detect(observer, cells: np.ndarray, shape: tuple[int, int], dcfg, occupancy_map: bool) -> tuple[list, np.ndarray]:
    """One frame set's detections over the floor ``cells`` (C, 3) of a grid of ``shape``, with the
    settings ``dcfg`` (:class:`mhtrack.config.DetectorConfig`) and the method ``occupancy_map``
    (else the floor scan): ([(position (3,), score)] best first, (C,) each cell's map occupancy or
    mean box fill for the heat maps)."""
    if occupancy_map:
        views = np.ones(len(observer.usable), bool)
        occupancy = observer.occupancy_map(cells, views)
        found = map_peaks(cells, occupancy, shape, dcfg.contact_radius)
        if found:
            found = filled_peaks(found, cells, observer, views, dcfg.occupancy_threshold, dcfg.min_views)
        return found, occupancy
    fill, in_view = observer.occupancy(cells)
    found = candidates(cells, fill, in_view, dcfg.occupancy_threshold, views_to_detect(in_view, dcfg.min_views),
                       dcfg.exclusion_radius)
    return found, mean_fill(fill, in_view)


def detections(source, cfg: Config, device, n: int, methods: dict[str, bool]):
    """Yield ``(i, {name: (detections, cell scores)}, {name: ms})`` for the first ``n`` frame sets of
    ``source``, each of ``methods`` (name: ``occupancy_map``) run on the same pre-processed frame
    set (:func:`detect`); ``cfg`` has its areas in force."""
    import time

    from mhtrack.pipeline import DeviceObserver, FrameProcessor
    processor = FrameProcessor(device, source.cameras, cfg)
    area = scan_area(cfg.areas.detection_area, cfg.areas.tracking_area, cfg.detector.edge_margin)
    cells, shape = floor_grid(area, cfg.detector.grid_step), grid_shape(area, cfg.detector.grid_step)
    for i in range(n):
        images, usable = stack_frames(source.read(i), source.cameras)
        processor.process(images, {})
        observer = DeviceObserver(processor, 0.0, usable)
        found, ms = {}, {}
        for name, occupancy_map in methods.items():
            t0 = time.perf_counter()
            found[name] = detect(observer, cells, shape, cfg.detector, occupancy_map)
            ms[name] = 1e3 * (time.perf_counter() - t0)
        yield i, found, ms


def run(input_dir, cfg: Config, out, frames: int | None = None, maps: bool = False, progress: bool = True,
        device=None, overwrite: bool = False) -> dict:
    """Detect in ``input_dir`` into ``out``; returns ``{"frames", "detections", "ms_per_frame"}``
    (the median milliseconds of detection per frame set)."""
    from mhtrack.pipeline import areas_in_force
    out = Path(out)
    if (out / "detections.csv").exists() and not overwrite:
        raise FileExistsError(f"{out / 'detections.csv'} exists (give --overwrite to replace it)")
    source = FolderSource(input_dir, cfg.cameras.names, cfg.cameras.calibration or None)
    cfg, _, warnings = areas_in_force(source, cfg)
    for warning in warnings:
        sys.stderr.write(f"mhtrack detect: warning: {warning}\n")
    if device is None:
        from mhtrack.device import configured_device
        device = configured_device(cfg.device.name)
    area = scan_area(cfg.areas.detection_area, cfg.areas.tracking_area, cfg.detector.edge_margin)
    shape = grid_shape(area, cfg.detector.grid_step)
    gt = read_ground_truth(input_dir) if maps else None
    n = len(source) if frames is None else min(int(frames), len(source))
    out.mkdir(parents=True, exist_ok=True)
    if maps:
        (out / "maps").mkdir(exist_ok=True)
    count, times = 0, []
    bar = Progress(n, "detect", enabled=progress)
    with open(out / "detections.csv", "w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(["frame", "x", "y", "score"])
        for i, answers, ms in detections(source, cfg, device, n, {"": cfg.detector.occupancy_map}):
            found, score = answers[""]
            times.append(ms[""])
            for position, value in found:
                writer.writerow([i, f"{position[0]:.4f}", f"{position[1]:.4f}", f"{value:.4f}"])
            fh.flush()
            count += len(found)
            if maps:
                people = gt[gt[:, 0] == i, 2:4] if gt is not None else np.empty((0, 2))
                cv2.imwrite(str(out / "maps" / f"{i:06d}.png"),
                            heat_map(score, shape, area, [p for p, _ in found], people))
            bar.update(note=f"detections {len(found)}")
    bar.close()
    return {"frames": n, "detections": count, "ms_per_frame": float(np.median(times)) if times else 0.0}
