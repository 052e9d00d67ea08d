"""``mhtrack track``: run the tracker over a source folder and record the run.

Writes ``RUN/tracks.csv`` and ``RUN/events.jsonl`` as it goes (flushed every frame, through
:class:`mhtrack.recorder.Recorder`), ``RUN/timings.json`` (per-stage milliseconds: per frame and
their medians), ``RUN/config.toml`` (the configuration in force, with the areas taken from the
input and the token left blank) and, if asked, ``RUN/top_view.png`` (trajectories on the floor)
and ``RUN/annotated.mkv`` (all views with each target's box).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np

from mhtrack.config import Config, dump_toml, without_token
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


GT_GREY = "0.6"  # the ground truth's colour in top_view.png


def top_view(tracks: dict, area, path, gt: dict | None = None, scale_px_per_m: int = 100) -> None:
    """Trajectories on the floor, in metres: each track in its colour with a circle at its start,
    a cross at its end and its id; the ground truth, if given, in grey underneath; the tracking
    area ``area`` (xmin, ymin, xmax, ymax) outlined.

    Args:
        tracks, gt: ``{id: [(x, y), ...]}`` in the order walked, metres.
        scale_px_per_m: pixels per metre of floor, unless that makes the floor under 400 or over
            1400 pixels across.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle

    paths = {k: np.asarray(v, float).reshape(-1, 2) for k, v in tracks.items()}
    truth = {k: np.asarray(v, float).reshape(-1, 2) for k, v in (gt or {}).items()}
    points = [p for p in (*paths.values(), *truth.values()) if len(p)]
    if len(area) == 4:
        points.append(np.reshape(area, (2, 2)))
    xy = np.concatenate(points) if points else np.zeros((1, 2))
    margin = 0.3
    (lx, ly), (hx, hy) = xy.min(axis=0) - margin, xy.max(axis=0) + margin
    longest = max(hx - lx, hy - ly)
    scale = float(np.clip(scale_px_per_m, 400 / longest, 1400 / longest))  # the floor 400-1400 px across
    fig = plt.figure(figsize=((hx - lx) * scale / 100, (hy - ly) * scale / 100))
    ax = fig.add_axes((0, 0, 1, 1))  # the floor fills the figure; labels and legend are added around it
    handles = []
    if len(area) == 4:
        x0, y0, x1, y1 = area
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="tab:blue", lw=1.2, ls="--"))
        handles.append(Line2D([], [], color="tab:blue", lw=1.2, ls="--", label="tracking area"))
    for pts in truth.values():
        ax.plot(pts[:, 0], pts[:, 1], color=GT_GREY, lw=4, solid_capstyle="round", zorder=1)
    if truth:
        handles.append(Line2D([], [], color=GT_GREY, lw=4, label="ground truth"))
    palette = plt.get_cmap("tab10" if len(paths) <= 10 else "tab20").colors
    for k, (tid, pts) in enumerate(sorted(paths.items())):
        if not len(pts):
            continue
        colour = palette[k % len(palette)]
        ax.plot(pts[:, 0], pts[:, 1], color=colour, lw=1.4, zorder=2)
        ax.plot(*pts[0], "o", ms=7, mfc="white", mec=colour, mew=1.8, zorder=3)
        ax.plot(*pts[-1], "x", ms=8, color=colour, mew=2.2, zorder=3)
        ax.annotate(str(tid), pts[-1], xytext=(5, 4), textcoords="offset points", color=colour,
                    fontsize=9, fontweight="bold", zorder=4)
    handles += [Line2D([], [], ls="", marker="o", ms=7, mfc="white", mec="0.2", mew=1.8, label="track start"),
                Line2D([], [], ls="", marker="x", ms=8, color="0.2", mew=2.2, label="track end (id)")]
    ax.set(xlim=(lx, hx), ylim=(ly, hy), xlabel="x (m)", ylabel="y (m)",
           title=f"{len(paths)} tracks" + (f", {len(truth)} ground-truth targets" if truth else ""))
    ax.set_aspect("equal")
    ax.grid(color="0.92", lw=0.6)
    ax.set_axisbelow(True)
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1), fontsize=8, frameon=False)
    fig.savefig(path, dpi=100, bbox_inches="tight")  # the legend beside the axes included
    plt.close(fig)


def ground_truth_paths(input_dir, frames: int) -> dict | None:
    """The floor paths ``{id: [(x, y), ...]}`` of ``input_dir/gt.csv`` (simulator output) over its
    first ``frames`` frames, for :func:`top_view`; None where there is none or it is unreadable."""
    from mhtrack.evaluation import read_ground_truth
    rows = read_ground_truth(input_dir)
    if rows is None:
        return None
    rows = rows[rows[:, 0] < frames]
    return {int(i): rows[rows[:, 1] == i, 2:4] for i in np.unique(rows[:, 1])} or None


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
    with Recorder(out, meta=meta, overwrite=overwrite, settings=cfg.recorder) as rec:
        (out / "config.toml").write_text("# the configuration in force; [server] token is left blank (a secret)\n"
                                         + dump_toml(without_token(cfg)), encoding="utf-8")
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
    (out / "timings.json").write_text(json.dumps({"median_ms": medians, "per_frame_ms": per_frame}, indent=1),
                                      encoding="utf-8")
    if cfg.recorder.top_view and trajectories:
        top_view(trajectories, cfg.areas.tracking_area, out / "top_view.png",
                 gt=ground_truth_paths(input_dir, len(per_frame)))
    engine.close()
    return medians
