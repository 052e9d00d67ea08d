"""``python -m bench start --suite DIR [--jobs N] [--out DIR]``: the people standing in the room
when tracking starts, over a suite of simulated scenes: how many of them the first frame set finds.

Only frame 0 of each scene is rendered. The tracker runs its first frame set on it with the
built-in configuration, which starts the background model from the empty room
(``background.empty_room_at_start``, :mod:`mhtrack.robustness.empty_room`); the people it finds
there (``people_at_start``) are scored against the ground truth of frame 0 inside the scenario's
tracking area, one to one within 0.5 m (:func:`mhtrack.evaluation.detection_metrics`). A person
it misses stays in the background model for as long as they stand; a find of no one restores
the room behind nobody. A suite of 30 takes about a minute, against most of an hour for
:mod:`bench.accuracy`: a quick look at the start, not a substitute for tracking the scenes.
Rows are cached in ``OUT/scenes/`` as :mod:`bench.accuracy` caches them; ``OUT/start.json`` and
``OUT/start.md`` hold the rows and the totals.
"""

from __future__ import annotations

import datetime
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.accuracy import (AccuracyError, _clock, git_commit, load_suite, machine_line, run_scenes, scene_fields,
                            source_hash, suite_arguments)
from mhtrack import evaluation
from mhtrack.config import load_config
from mhtrack.simulator.scenario import load_scenario
from mhtrack.simulator.writer import simulate


def people_found_at_start(sim: Path, device) -> np.ndarray:
    """The floor positions (N, 2), metres, of the people the tracker finds in the first frame set
    of the rendered scene ``sim``."""
    from mhtrack.pipeline import TrackerEngine
    from mhtrack.sources import FolderSource
    snapshot = TrackerEngine(FolderSource(sim), load_config(None), device).step()
    found = [e["positions"] for e in snapshot.events if e["type"] == "people_at_start"]
    return np.array(found[0] if found else [], np.float64).reshape(-1, 2)


def run_scene(scene, out: Path) -> dict:
    """Render frame 0 of one scene, run the first frame set on it and score its finds."""
    from mhtrack.device import default_device
    sc = load_scenario(scene.path)
    area = sc.room.tracking_area
    with tempfile.TemporaryDirectory(prefix=f"start-{scene.name}-") as tmp:
        t0 = time.perf_counter()
        sim = simulate(sc, Path(tmp) / "sim", 1, progress=False)
        t1 = time.perf_counter()
        found = people_found_at_start(sim, default_device())
        t2 = time.perf_counter()
        gt = evaluation.read_positions(sim / "gt.csv")
    gt = evaluation.within_area(gt[gt[:, 0] == 0], area)
    detections = np.column_stack([np.zeros(len(found)), found, np.ones(len(found))])
    score = evaluation.detection_metrics(gt, detections)
    return {**scene_fields(scene.name, sc, 1), "people": score["people"], "found": score["matches"],
            "missed": score["misses"], "false": score["false_positives"], "render_s": t1 - t0,
            "start_s": t2 - t1, "device": default_device().info.label}


def describe(row: dict) -> str:
    """A scene's progress line."""
    return (f"found {row['found']} of {row['people']}, {row['false']} of no one  "
            f"{_clock(row['render_s'] + row['start_s'])}")


def aggregate(rows: list[dict]) -> dict:
    """The totals over the scenes: people at start, found, missed, finds of no one; the share found."""
    total = {key: int(sum(r[key] for r in rows)) for key in ("people", "found", "missed", "false")}
    return {"scenes": len(rows), **total, "recall": total["found"] / total["people"] if total["people"] else None}


def markdown(report: dict) -> str:
    """The report as Markdown: a row per scene, then the totals."""
    agg = report["aggregates"]
    lines = [f"# People at start on {report['suite']}", "",
             f"{report['date']}, commit {report['commit']}; {report['machine']}", "",
             "| scene | cameras | room (m) | people at start | found | missed | finds of no one |",
             "|---|---|---|---|---|---|---|"]
    for r in report["scenes"]:
        room = " x ".join(f"{v:g}" for v in r["room_m"][:2])
        lines.append(f"| {r['name']} | {r['cameras']} | {room} | {r['people']} | {r['found']} | {r['missed']} "
                     f"| {r['false']} |")
    share = "—" if agg["recall"] is None else f"{agg['recall']:.0%}"
    lines += ["", f"- {agg['scenes']} scene(s): {agg['found']} of {agg['people']} people at start found ({share}), "
              f"{agg['false']} finds of no one"]
    if report["skipped"]:
        lines += ["", "## Skipped", ""] + [f"- {s['name']}: {s['error']}" for s in report["skipped"]]
    return "\n".join(lines) + "\n"


def run_suite(suite: Path, out: Path, jobs: int = 1, log=None) -> dict:
    """Run every scene of ``suite`` not yet cached in ``out``; write and return the report."""
    log = log or (lambda line: print(line, file=sys.stderr, flush=True))
    scenes, skipped = load_suite(suite, 1, source_hash(Path(__file__)), log)
    by_name, failed = run_scenes(scenes, out, jobs, log, run=run_scene, summary=describe)
    rows = [by_name[s.name] for s in scenes if s.name in by_name]
    report = {"suite": str(suite), "date": datetime.datetime.now().isoformat(timespec="seconds"),
              "commit": git_commit(), "machine": machine_line(rows), "scenes": rows,
              "skipped": skipped + failed, "aggregates": aggregate(rows)}
    out.mkdir(parents=True, exist_ok=True)
    (out / "start.json").write_text(json.dumps(report, indent=1), encoding="utf-8")
    (out / "start.md").write_text(markdown(report), encoding="utf-8")
    return report


def main(argv=None) -> int:
    args, out = suite_arguments(argv, "start", __doc__.split("\n\n")[0])
    if args.frames is not None:
        print("python -m bench start: --frames does not apply, only frame 0 is rendered", file=sys.stderr)
        return 2
    try:
        report = run_suite(args.suite, out, args.jobs)
    except AccuracyError as exc:
        print(f"python -m bench start: {exc}", file=sys.stderr)
        return 2
    agg = report["aggregates"]
    print(f"{agg['found']} of {agg['people']} people at start found, {agg['false']} finds of no one")
    print(f"wrote {out / 'start.json'} and {out / 'start.md'}")
    return 1 if report["skipped"] else 0
