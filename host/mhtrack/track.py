"""``mhtrack track``: run the tracker over a source folder and record the run.

Writes ``RUN/tracks.csv`` and ``RUN/events.jsonl`` as it goes (flushed every frame, through
:class:`mhtrack.recorder.Recorder`), ``RUN/timings.json`` (per-stage milliseconds: per frame and
their medians), ``RUN/config.toml`` (the configuration in force, with the areas taken from the input) and, if asked, ``RUN/top_view.png``
(trajectories on the floor) and ``RUN/annotated.mkv`` (all views with each target's box).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np

from mhtrack.config import Config, dump_toml
from mhtrack.progress import Progress
from mhtrack.recorder import Recorder
from mhtrack.sources import FolderSource


def target_colour(target_id: int) -> tuple[int, int, int]:
    """A distinct BGR colour per target id (golden-angle hues)."""
    hue = int((target_id * 137.508) % 180)
    bgr = cv2.cvtColor(np.uint8([[[hue, 220, 255]]]), cv2.COLOR_HSV2BGR)[0, 0]
    return tuple(int(c) for c in bgr)


def annotate(images: dict, snapshot, names) -> np.ndarray:
    """All views side by side in a grid, each target's projected box in its colour."""
    tiles = []
    for name in names:
        img = images.get(name)
        if img is None:
            continue
        img = img.copy()
        for t in snapshot.targets:
            r = t.regions.get(name)
            if r is None:
                continue
            c = target_colour(t.id)
            cv2.rectangle(img, (int(r[0]), int(r[1])), (int(r[2]) - 1, int(r[3]) - 1), c, 2)
            cv2.putText(img, str(t.id), (int(r[0]) + 2, int(r[1]) + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.5, c, 1)
        cv2.putText(img, f"{name}  frame {snapshot.frame}", (6, img.shape[0] - 8), cv2.FONT_HERSHEY_SIMPLEX,
                    0.45, (255, 255, 255), 1)
        tiles.append(img)
    cols = 2 if len(tiles) > 1 else 1
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i:i + cols]) for i in range(0, len(tiles), cols)]
    return np.vstack(rows)


def top_view(tracks: dict, area, path, gt: dict | None = None, scale_px_per_m: int = 100) -> None:
    """Trajectories on the floor: each track in its colour (ground truth in grey if given)."""
    x0, y0, x1, y1 = area
    margin = 0.5
    w, h = int((x1 - x0 + 2 * margin) * scale_px_per_m), int((y1 - y0 + 2 * margin) * scale_px_per_m)
    img = np.full((h, w, 3), 255, np.uint8)

    def px(x, y):
        return int((x - x0 + margin) * scale_px_per_m), int(h - (y - y0 + margin) * scale_px_per_m)

    cv2.rectangle(img, px(x0, y1), px(x1, y0), (200, 120, 0), 2)
    for pts in (gt or {}).values():
        cv2.polylines(img, [np.array([px(x, y) for x, y in pts], np.int32)], False, (170, 170, 170), 3)
    for tid, pts in tracks.items():
        c = target_colour(tid)
        cv2.polylines(img, [np.array([px(x, y) for x, y in pts], np.int32)], False, c, 2)
        cv2.putText(img, str(tid), px(*pts[-1]), cv2.FONT_HERSHEY_SIMPLEX, 0.6, c, 2)
    cv2.imwrite(str(path), img)


def run(input_dir, cfg: Config, out, frames: int | None = None, video: bool | None = None,
        progress: bool = True, device=None, overwrite: bool = False, seed: int = 0, on_engine=None,
        label: str = "track") -> dict:
    """Track ``input_dir`` into the run folder ``out``; returns the median stage timings (ms).
    ``seed``: of the particle filters' random numbers; ``on_engine``: called with the
    :class:`~mhtrack.pipeline.TrackerEngine` before the first frame (e.g. to wrap its observer);
    ``label``: of the progress line."""
    from mhtrack.pipeline import TrackerEngine
    source = FolderSource(input_dir, cfg.cameras.names, cfg.cameras.calibration or None)
    engine = TrackerEngine(source, cfg, device=device, seed=seed)
    cfg = engine.cfg
    for warning in engine.warnings:
        sys.stderr.write(f"mhtrack {label}: warning: {warning}\n")
    if on_engine is not None:
        on_engine(engine)
    out = Path(out)
    n = len(source) if frames is None else min(int(frames), len(source))
    video = cfg.recorder.video if video is None else video
    writer = None
    per_frame: list[dict] = []
    trajectories: dict[int, list] = {}
    meta = {"fps": source.fps, "cameras": source.camera_names, "source": str(input_dir),
            "tracking_area": list(engine.areas.tracking), "areas_from": engine.areas.origin,
            "warnings": engine.warnings}
    with Recorder(out, meta=meta, overwrite=overwrite) as rec:
        (out / "config.toml").write_text(dump_toml(cfg))
        bar = Progress(n, label, enabled=progress)
        for i in range(n):
            snap = engine.step()
            if snap is None:
                break
            rec.write(snap)
            per_frame.append(dict(snap.timings_ms))
            for t in snap.targets:
                trajectories.setdefault(t.id, []).append(t.position[:2])
            if video:
                frame = annotate(engine.latest_images(), snap, source.camera_names)
                if writer is None:
                    writer = cv2.VideoWriter(str(out / "annotated.mkv"), cv2.VideoWriter_fourcc(*"MJPG"),
                                             source.fps, (frame.shape[1], frame.shape[0]))
                writer.write(frame)
            bar.update(note=f"targets {len(snap.targets)}")
        bar.close()
    if writer is not None:
        writer.release()
    stages = sorted({k for t in per_frame for k in t})
    medians = {k: float(np.median([t.get(k, 0.0) for t in per_frame])) for k in stages}
    (out / "timings.json").write_text(json.dumps({"median_ms": medians, "per_frame_ms": per_frame}, indent=1))
    if cfg.recorder.top_view and trajectories:
        top_view(trajectories, cfg.areas.tracking_area, out / "top_view.png")
    engine.close()
    return medians
