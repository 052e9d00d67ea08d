"""``python -m bench detection --suite DIR [--jobs N] [--out DIR] [--frames N]``: detection alone
over a suite of simulated scenes, the occupancy map against the thesis's floor scan.

Each scene is rendered into a temporary folder; both of the tracker's ways of finding people run
on the same pre-processed frame sets, with no tracking (:func:`mhtrack.apps.detect.detections`): the
peaks of the occupancy map whose box is filled in enough views (``map``) and the floor scan
(``scan``), with the built-in configuration otherwise. Each is scored as on Wildtrack (MODA, MODP,
precision, recall; matched at 0.5 m) inside the scenario's own tracking area. Rows are cached in
``OUT/scenes/`` as :mod:`bench.accuracy` caches them; ``OUT/detection.json`` and
``OUT/detection.md`` hold the rows and the medians, 10th percentiles and worst scenes of each
method.
"""

from __future__ import annotations

import datetime
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.accuracy import (AccuracyError, _clock, _num, _stats, git_commit, load_suite, machine_line, run_scenes,
                            scene_fields, source_hash, suite_arguments)
from mhtrack import evaluation
from mhtrack.config import load_config
from mhtrack.simulator.scenario import load_scenario
from mhtrack.simulator.writer import simulate

METHODS = {"map": True, "scan": False}  # name: detector.occupancy_map
SCORES = ("moda", "modp", "precision", "recall")


def detect_scene(sim: Path, frames: int, device) -> dict[str, np.ndarray]:
    """Each method's detections over the first ``frames`` frame sets of the rendered scene ``sim``:
    {name: (D, 4) frame, x, y, score}."""
    from mhtrack.apps.detect import detections
    from mhtrack.pipeline import areas_in_force
    from mhtrack.sources import FolderSource
    cfg = load_config(None)
    source = FolderSource(sim, cfg.cameras.names, None)
    cfg, _, _ = areas_in_force(source, cfg)
    rows = {name: [] for name in METHODS}
    for i, answers, _ in detections(source, cfg, device, min(frames, len(source)), METHODS):
        for name, (found, _) in answers.items():
            rows[name] += [(i, p[0], p[1], score) for p, score in found]
    return {name: np.array(r, np.float64).reshape(-1, 4) for name, r in rows.items()}


def run_scene(scene, out: Path) -> dict:
    """Render one scene, run both methods on it and score them; the images live only meanwhile."""
    from mhtrack.device import default_device
    sc = load_scenario(scene.path)
    area = sc.room.tracking_area
    with tempfile.TemporaryDirectory(prefix=f"detection-{scene.name}-") as tmp:
        t0 = time.perf_counter()
        sim = simulate(sc, Path(tmp) / "sim", scene.frames, progress=False)
        t1 = time.perf_counter()
        found = detect_scene(sim, scene.frames, default_device())
        t2 = time.perf_counter()
        gt = evaluation.within_area(evaluation.read_positions(sim / "gt.csv"), area)
    scores = {name: evaluation.detection_metrics(gt, evaluation.within_area(d, area, x_column=1))
              for name, d in found.items()}
    return {**scene_fields(scene.name, sc, scene.frames), "people": int(len(np.unique(gt[:, 1]))),
            "render_s": t1 - t0, "detect_s": t2 - t1, "device": default_device().info.label, **scores}


def describe(row: dict) -> str:
    """A scene's progress line: each method's MODA and the wall time."""
    moda = "  ".join(f"{name} MODA {_num(row[name]['moda'])}" for name in METHODS)
    return f"{moda}  {_clock(row['render_s'] + row['detect_s'])}"


def aggregate(rows: list[dict]) -> dict:
    """Per method, the median, 10th percentile and minimum of each score over the scenes that have
    it, and the worst scene by MODA."""
    out = {"scenes": len(rows)}
    for name in METHODS:
        scored = [r for r in rows if r[name]["moda"] is not None]
        out[name] = {key: _stats([r[name][key] for r in rows if r[name][key] is not None]) for key in SCORES}
        out[name]["worst_scene"] = min(scored, key=lambda r: r[name]["moda"])["name"] if scored else None
    return out


def markdown(report: dict) -> str:
    """The report as Markdown: a row per scene with both methods, then the aggregates."""
    head = " | ".join(f"{name} {key}" for name in METHODS for key in ("MODA", "precision", "recall"))
    lines = [f"# Detection on {report['suite']}", "",
             f"{report['date']}, commit {report['commit']}; {report['machine']}", "",
             f"| scene | cameras | people | room (m) | frames | {head} |",
             "|---|---|---|---|---|" + "---|" * (3 * len(METHODS))]
    for r in report["scenes"]:
        room = " x ".join(f"{v:g}" for v in r["room_m"][:2])
        cells = " | ".join(_num(r[name][key]) for name in METHODS for key in ("moda", "precision", "recall"))
        lines.append(f"| {r['name']} | {r['cameras']} | {r['people']} | {room} | {r['frames']} | {cells} |")
    lines += ["", "## Aggregates", "", "| method | score | median | p10 | min |", "|---|---|---|---|---|"]
    for name in METHODS:
        for key in SCORES:
            st = report["aggregates"][name][key] or {"median": None, "p10": None, "min": None}
            lines.append(f"| {name} | {key} | {_num(st['median'])} | {_num(st['p10'])} | {_num(st['min'])} |")
    lines += [""] + [f"- worst scene by {name} MODA: {report['aggregates'][name]['worst_scene']}"
                     for name in METHODS]
    if report["skipped"]:
        lines += ["", "## Skipped", ""] + [f"- {s['name']}: {s['error']}" for s in report["skipped"]]
    return "\n".join(lines) + "\n"


def run_suite(suite: Path, out: Path, frames: int | None = None, jobs: int = 1, log=None) -> dict:
    """Run every scene of ``suite`` not yet cached in ``out``; write and return the report."""
    log = log or (lambda line: print(line, file=sys.stderr, flush=True))
    scenes, skipped = load_suite(suite, frames, source_hash(Path(__file__)), log)
    by_name, failed = run_scenes(scenes, out, jobs, log, run=run_scene, summary=describe)
    rows = [by_name[s.name] for s in scenes if s.name in by_name]
    report = {"suite": str(suite), "date": datetime.datetime.now().isoformat(timespec="seconds"),
              "commit": git_commit(), "machine": machine_line(rows), "frames": frames,
              "scenes": rows, "skipped": skipped + failed, "aggregates": aggregate(rows)}
    out.mkdir(parents=True, exist_ok=True)
    (out / "detection.json").write_text(json.dumps(report, indent=1))
    (out / "detection.md").write_text(markdown(report))
    return report


def main(argv=None) -> int:
    args, out = suite_arguments(argv, "detection", __doc__.split("\n\n")[0])
    try:
        report = run_suite(args.suite, out, args.frames, args.jobs)
    except AccuracyError as exc:
        print(f"python -m bench detection: {exc}", file=sys.stderr)
        return 2
    for name in METHODS:
        st = report["aggregates"][name]["moda"] or {"median": None, "p10": None, "min": None}
        print(f"{name}: MODA median {_num(st['median'])}, p10 {_num(st['p10'])}, min {_num(st['min'])}")
    print(f"wrote {out / 'detection.json'} and {out / 'detection.md'}")
    return 1 if report["skipped"] else 0
