"""``python -m bench accuracy --suite DIR [--jobs N] [--out DIR] [--frames N]``: the accuracy of
the tracker over a suite of simulated scenes.

A suite is a folder of scenario TOML files (:mod:`mhtrack.simulator.scenario`). Each scene is
rendered into a temporary folder, tracked with the built-in configuration, and evaluated against
its ground truth inside the scenario's own tracking area. The rendered images are deleted once
the scene is tracked; the run folder (tracks, events, timings, a copy of gt.csv) stays in
``OUT/runs/<scene>/``. Each scene's row is cached in ``OUT/scenes/<scene>.json`` under a key of the
scenario text, the frame count and the tracker's source, so a rerun only does what changed or was
never finished. ``OUT/accuracy.json`` and ``OUT/accuracy.md`` hold the rows, the aggregates over
the suite and the failures broken down by kind (:func:`failure_breakdown`).
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from mhtrack import evaluation
from mhtrack.apps import track
from mhtrack.config import ConfigError, load_config
from mhtrack.rig import DETECTION_INSET_M
from mhtrack.simulator.render import SimulatorError
from mhtrack.simulator.scenario import Scenario, ScenarioError, load_scenario
from mhtrack.simulator.writer import simulate
from mhtrack.snapshot import SourceError

LATE_S = 1.0  # a person first matched more than this long after entering the area registered late
# the sub-kinds of misses and false positives (each a part of them, not a partition):
DISPLACED_M = 1.0  # a false positive this close to a person missed in its frame is a track beside them
STILL_M = 0.2  # a person missed this close to where they were first seen has not moved from there
EDGE_M = DETECTION_INSET_M  # a person missed this close to the tracking area's edge is at its edge
REPO = Path(__file__).resolve().parents[1]
# what a bad scene raises while it is rendered, tracked or evaluated: it is skipped, the suite goes on
SCENE_ERRORS = (ConfigError, SimulatorError, SourceError, evaluation.EvaluationError)


class AccuracyError(Exception):
    """The suite cannot be run at all (no folder, no scenario in it)."""


@dataclass(frozen=True)
class Scene:
    """One scene to run: ``name`` is the file's stem, unique within the suite folder."""

    name: str
    path: Path
    frames: int
    key: str  # cache key, see cache_key


# ---- failure breakdown ------------------------------------------------------------------------

def _entries(gt: np.ndarray, pairs: dict, fps: float) -> dict:
    """Per ground-truth person: the unmatched frames before and after their first match.

    Args:
        gt: (N, 5) rows frame, id, x, y, z; pairs: ``{(frame, gt_id): track_id}`` of the matches.
    """
    out = {"entry_missed_frames": 0, "never_matched_people": 0, "entry_delays": [], "late_people": 0,
           "lost_frames": 0}
    for gid in np.unique(gt[:, 1]).astype(int):
        frames = np.sort(gt[gt[:, 1] == gid, 0].astype(int))
        hit = np.array([(int(f), int(gid)) in pairs for f in frames])
        if not hit.any():
            out["never_matched_people"] += 1
            out["entry_missed_frames"] += len(frames)
            continue
        first = int(np.argmax(hit))
        delay = int(frames[first] - frames[0])
        out["entry_missed_frames"] += first
        out["lost_frames"] += int(np.count_nonzero(~hit[first:]))
        out["entry_delays"].append(delay)
        out["late_people"] += int(delay > LATE_S * fps)
    return out


def _ghosts(tracks: np.ndarray, pairs: dict) -> dict:
    """Track frames matched to nobody, and the track ids never matched to anyone.

    Args:
        tracks: (M, 5) rows frame, id, x, y, z; pairs: ``{(frame, gt_id): track_id}`` of the matches.
    """
    matched = {(f, t) for (f, _), t in pairs.items()}
    ids = tracks[:, 1].astype(int)
    hit = np.array([(int(f), int(t)) in matched for f, t in zip(tracks[:, 0], ids)], dtype=bool)
    return {"ghost_frames": int(np.count_nonzero(~hit)), "pure_ghost_tracks": len(set(ids) - set(ids[hit]))}


def _where(gt: np.ndarray, tracks: np.ndarray, events, area) -> dict:
    """Sub-kinds of the misses and false positives by where they lie: false positives beside a
    person missed in their frame, misses of people on the spot where they were first seen, and
    misses at the tracking area's edge (``area`` xmin, ymin, xmax, ymax; None: not counted).

    Args:
        gt, tracks: (N, 5) and (M, 5) rows frame, id, x, y, z (m); events: py-motmetrics's
            ``mot_events`` of their match.
    """
    xy_gt = {(int(f), int(g)): (x, y) for f, g, x, y, _ in gt}
    xy_track = {(int(f), int(t)): (x, y) for f, t, x, y, _ in tracks}
    first = {}
    for f, g, x, y, _ in gt:
        first.setdefault(int(g), (x, y))
    missed: dict[int, list] = {}
    out = {"displaced_frames": 0, "still_missed_frames": 0, "edge_missed_frames": 0}
    for (f, _), kind, o in zip(events.index, events.Type, events.OId):
        if kind == "MISS":
            x, y = xy_gt[(int(f), int(o))]
            missed.setdefault(int(f), []).append((x, y))
            out["still_missed_frames"] += int(np.hypot(x - first[int(o)][0], y - first[int(o)][1]) < STILL_M)
            if area is not None:
                x0, y0, x1, y1 = area
                out["edge_missed_frames"] += int(min(x - x0, y - y0, x1 - x, y1 - y) < EDGE_M)
    for (f, _), kind, h in zip(events.index, events.Type, events.HId):
        if kind == "FP" and int(f) in missed:
            p = np.array(xy_track[(int(f), int(h))])
            out["displaced_frames"] += int(np.hypot(*(np.array(missed[int(f)]) - p).T).min() < DISPLACED_M)
    return out


def failure_breakdown(gt: np.ndarray, tracks: np.ndarray, fps: float, gate_m: float = 0.5,
                      area=None) -> dict:
    """Where the misses, false positives and identity switches of a run come from.

    Args:
        gt, tracks: (N, 5) and (M, 5) rows frame, id, x, y, z (m), already cut to the tracking area.
        fps: frames per second of the scene (for :data:`LATE_S`); gate_m: as :func:`evaluation.match`.
    Returns:
        entry_missed_frames: person-frames from a person's first frame until their first match (all
            the frames of a person never matched); never_matched_people: persons never matched;
        entry_delays: first matched frame - first frame, per person ever matched (frames, by gt id);
        late_people: persons whose entry delay exceeds LATE_S seconds;
        lost_frames: person-frames unmatched after the person's first match;
        ghost_frames: track frames matched to nobody (py-motmetrics's false positives);
        pure_ghost_tracks: track ids matched to nobody in any frame;
        switches: py-motmetrics's identity switches;
        displaced_frames, still_missed_frames, edge_missed_frames: :func:`_where` (``area``, the
            tracking area, for the last).
        entry_missed_frames + lost_frames are py-motmetrics's misses.
    """
    acc, pairs = evaluation.match(gt, tracks, gate_m)
    return {**_entries(gt, pairs, fps), **_ghosts(tracks, pairs),
            "switches": int(np.count_nonzero(acc.mot_events.Type == "SWITCH")),
            **_where(gt, tracks, acc.mot_events, area)}


def total_breakdown(breakdowns: list[dict]) -> dict:
    """The scenes' breakdowns summed; the entry delays pooled into their median and max (frames)."""
    delays = [d for b in breakdowns for d in b["entry_delays"]]
    total = {k: sum(b[k] for b in breakdowns) for k in breakdowns[0] if k != "entry_delays"} if breakdowns else {}
    total["entry_delay_median"] = float(np.median(delays)) if delays else None
    total["entry_delay_max"] = max(delays) if delays else None
    return total


# ---- one scene ---------------------------------------------------------------------------------

def _finite(v) -> float | None:
    """``v`` as a float, None where py-motmetrics gave NaN or inf (a scene with nobody in the area)."""
    return float(v) if v is not None and np.isfinite(v) else None


def worst_sigma(metrics: dict) -> float | None:
    """The largest per-target standard deviation of the position error, max(σx, σy) over the targets
    (m); None when no target was ever matched."""
    sig = [max(t["std_x_m"], t["std_y_m"]) for t in metrics["targets"] if t["std_x_m"] is not None]
    return max(sig) if sig else None


def evaluate_run(run_dir: Path, sc: Scenario) -> tuple[dict, dict]:
    """The metrics (:func:`evaluation.evaluate`) and :func:`failure_breakdown` of a run folder that
    holds tracks.csv and gt.csv, inside the scenario's tracking area."""
    area = sc.room.tracking_area
    gt = evaluation.within_area(evaluation.read_positions(run_dir / "gt.csv"), area)
    tracks = evaluation.within_area(evaluation.read_positions(run_dir / "tracks.csv"), area)
    metrics, _ = evaluation.evaluate(gt, tracks)
    return metrics, failure_breakdown(gt, tracks, sc.scenario.fps, area=area)


def scene_fields(name: str, sc: Scenario, frames: int) -> dict:
    """What a report says of a scene: its name, frames, rate, rig and room."""
    return {"name": name, "frames": frames, "fps": sc.scenario.fps, "cameras": len(sc.cameras),
            "resolution": " ".join(sorted({f"{c.resolution[0]}x{c.resolution[1]}" for c in sc.cameras})),
            "room_m": list(sc.room.size)}


def scene_row(name: str, sc: Scenario, frames: int, metrics: dict, breakdown: dict, times: dict) -> dict:
    """One scene's row of the report; ``times``: render_s, track_s (wall seconds) and device."""
    return {**scene_fields(name, sc, frames), "people": int(metrics["gt_targets"]),
            "mota": _finite(metrics["mota"]), "idf1": _finite(metrics["idf1"]),
            "id_switches": metrics["id_switches"], "false_positives": metrics["false_positives"],
            "misses": metrics["misses"], "worst_sigma_m": worst_sigma(metrics),
            "frame_sets_per_s": frames / times["track_s"], **times, "breakdown": breakdown}


def run_scene(scene: Scene, out: Path) -> dict:
    """Render, track and evaluate one scene; the images live only while it is tracked."""
    from mhtrack.device import default_device
    sc = load_scenario(scene.path)
    run_dir = out / "runs" / scene.name
    with tempfile.TemporaryDirectory(prefix=f"accuracy-{scene.name}-") as tmp:
        t0 = time.perf_counter()
        sim = simulate(sc, Path(tmp) / "sim", scene.frames, progress=False)
        t1 = time.perf_counter()
        # one device per process: its built programs serve every scene the process runs
        track.run(sim, load_config(None), run_dir, progress=False, overwrite=True, device=default_device())
        t2 = time.perf_counter()
        shutil.copy(sim / "gt.csv", run_dir / "gt.csv")
    metrics, breakdown = evaluate_run(run_dir, sc)
    times = {"render_s": t1 - t0, "track_s": t2 - t1, "device": default_device().info.label}
    return scene_row(scene.name, sc, scene.frames, metrics, breakdown, times)


def _attempt(scene: Scene, out: Path, run=run_scene) -> tuple[dict | None, str | None]:
    """``run``'s row (:func:`run_scene` or another runner's), or the one-line reason the scene
    could not be run."""
    try:
        return run(scene, out), None
    except SCENE_ERRORS as exc:
        return None, one_line(exc)


# ---- cache -------------------------------------------------------------------------------------

def source_hash(runner: Path = Path(__file__)) -> str:
    """SHA-256 of what decides a scene's result: the mhtrack package's files (host code, built-in
    configuration, data), its kernels, this module and the ``runner`` module."""
    import mhtrack
    from mhtrack.device import kernels_dir
    files = [p for root in (Path(mhtrack.__file__).parent, kernels_dir()) for p in root.rglob("*")
             if p.is_file() and "__pycache__" not in p.parts] + [Path(__file__), Path(runner)]
    h = hashlib.sha256()
    for p in sorted(set(p.resolve() for p in files)):
        h.update(str(p.relative_to(REPO) if p.is_relative_to(REPO) else p.name).encode() + b"\0")
        h.update(p.read_bytes())
    return h.hexdigest()


def cache_key(scenario_text: str, frames: int, code: str) -> str:
    """The key a cached row must carry to be reused: hex SHA-256 of the code hash, frames, scenario."""
    return hashlib.sha256(f"{code}\n{frames}\n{scenario_text}".encode()).hexdigest()


def cached_row(path: Path, key: str) -> dict | None:
    """The row cached at ``path`` if its key is ``key``; None if absent, stale or unreadable."""
    try:
        entry = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return entry["row"] if isinstance(entry, dict) and entry.get("key") == key else None


def store_row(path: Path, key: str, row: dict) -> None:
    """Write the row atomically, so that a run killed while writing leaves no half file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"key": key, "row": row}, indent=1))
    os.replace(tmp, path)


# ---- the suite ---------------------------------------------------------------------------------

def one_line(exc: Exception) -> str:
    """An error's message on one line (a ScenarioError lists its problems one a line)."""
    return "; ".join(part.strip() for part in str(exc).splitlines() if part.strip())


def load_suite(suite: Path, frames: int | None, code: str, log) -> tuple[list[Scene], list[dict]]:
    """The suite's valid scenes, in file-name order, and the skipped files with their reasons."""
    if not suite.is_dir():
        raise AccuracyError(f"{suite}: not a folder")
    files = sorted(suite.glob("*.toml"))
    if not files:
        raise AccuracyError(f"{suite}: no scenario files (*.toml) in it")
    scenes, skipped = [], []
    for path in files:
        try:
            sc = load_scenario(path)
        except ScenarioError as exc:
            skipped.append({"name": path.stem, "error": one_line(exc)})
            log(f"skipped {skipped[-1]['error']}")
            continue
        n = frames or sc.scenario.frames
        scenes.append(Scene(path.stem, path, n, cache_key(sc.source_text, n, code)))
    return scenes, skipped


def _execute(todo: list[Scene], out: Path, jobs: int, run):
    """Yield ``(scene, row, error)`` as the scenes finish, ``jobs`` at a time in worker processes."""
    if jobs == 1:
        for scene in todo:
            yield scene, *_attempt(scene, out, run)
        return
    # spawned, not forked: a forked OpenCL or OpenGL context is not to be trusted
    with ProcessPoolExecutor(jobs, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(_attempt, scene, out, run): scene for scene in todo}
        for future in as_completed(futures):
            yield futures[future], *future.result()


def _clock(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    return f"{m // 60}:{m % 60:02d}:{s:02d}" if m >= 60 else f"{m}:{s:02d}"


def _mota(row: dict) -> str:
    return "n/a" if row["mota"] is None else f"{row['mota']:.3f}"


def describe(row: dict) -> str:
    """A tracked scene's progress line: its MOTA and wall time."""
    return f"MOTA {_mota(row)}  {_clock(row['render_s'] + row['track_s'])}"


def run_scenes(scenes: list[Scene], out: Path, jobs: int, log, run=run_scene,
               summary=describe) -> tuple[dict[str, dict], list[dict]]:
    """Rows by scene name (cached or run now, by ``run``) and the scenes that failed; one progress
    line each, ``summary`` of its row."""
    rows, failed = {}, []
    todo = []
    for scene in scenes:
        row = cached_row(out / "scenes" / f"{scene.name}.json", scene.key)
        if row is None:
            todo.append(scene)
        else:
            rows[scene.name] = row
            log(f"{scene.name}: cached, {summary(row)}")
    start = time.perf_counter()
    for done, (scene, row, error) in enumerate(_execute(todo, out, jobs, run), start=1):
        elapsed = time.perf_counter() - start
        eta = elapsed / done * (len(todo) - done)
        if error is not None:
            failed.append({"name": scene.name, "error": error})
            log(f"[{done}/{len(todo)}] {scene.name}: skipped: {error}  ETA {_clock(eta)}")
            continue
        store_row(out / "scenes" / f"{scene.name}.json", scene.key, row)
        rows[scene.name] = row
        log(f"[{done}/{len(todo)}] {scene.name}: {summary(row)}  ETA {_clock(eta)}")
    return rows, failed


def _stats(values: list[float]) -> dict | None:
    """Median, 10th percentile and minimum; None for no values."""
    if not values:
        return None
    return {"median": float(np.median(values)), "p10": float(np.percentile(values, 10)), "min": float(min(values))}


def aggregate(rows: list[dict]) -> dict:
    """The suite's figures from its rows (scenes whose MOTA or σ is None left out of those)."""
    scored = [r for r in rows if r["mota"] is not None]
    sigmas = [r["worst_sigma_m"] for r in rows if r["worst_sigma_m"] is not None]
    return {"scenes": len(rows),
            "mota": _stats([r["mota"] for r in scored]),
            "idf1": _stats([r["idf1"] for r in rows if r["idf1"] is not None]),
            "switches_per_scene": float(np.mean([r["id_switches"] for r in rows])) if rows else None,
            "worst_sigma_m_median": float(np.median(sigmas)) if sigmas else None,
            "worst_scene": min(scored, key=lambda r: r["mota"])["name"] if scored else None,
            "frame_sets_per_s_median": float(np.median([r["frame_sets_per_s"] for r in rows])) if rows else None,
            "render_s": sum(r["render_s"] for r in rows), "track_s": sum(r["track_s"] for r in rows)}


def git_commit() -> str | None:
    """``git describe --always --dirty`` of the checkout, None outside git."""
    try:
        return subprocess.run(["git", "describe", "--always", "--dirty"], cwd=REPO, capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def machine_line(rows: list[dict]) -> str:
    """Host, processor, cores, and the OpenCL device(s) the rows were tracked on."""
    devices = ", ".join(sorted({r["device"] for r in rows})) or "none"
    return f"{platform.node()} ({platform.processor() or platform.machine()}, {os.cpu_count()} cores); device: {devices}"


def run_suite(suite: Path, out: Path, frames: int | None = None, jobs: int = 1, log=None) -> dict:
    """Run every scene of ``suite`` not yet cached in ``out``; write and return the report.

    ``log``: called with each progress line (default: print to stderr).
    """
    log = log or (lambda line: print(line, file=sys.stderr, flush=True))
    scenes, skipped = load_suite(suite, frames, source_hash(), log)
    by_name, failed = run_scenes(scenes, out, jobs, log)
    rows = [by_name[s.name] for s in scenes if s.name in by_name]
    report = {"suite": str(suite), "date": datetime.datetime.now().isoformat(timespec="seconds"),
              "commit": git_commit(), "machine": machine_line(rows), "frames": frames,
              "scenes": rows, "skipped": skipped + failed, "aggregates": aggregate(rows),
              "breakdown": total_breakdown([r["breakdown"] for r in rows])}
    out.mkdir(parents=True, exist_ok=True)
    (out / "accuracy.json").write_text(json.dumps(report, indent=1))
    (out / "accuracy.md").write_text(markdown(report))
    if rows:
        plot(report, out / "accuracy.png")
    return report


# ---- output ------------------------------------------------------------------------------------

def _num(v, fmt: str = ".3f", scale: float = 1.0) -> str:
    return "n/a" if v is None else format(v * scale, fmt)


def aggregate_lines(agg: dict) -> list[str]:
    """The aggregates as a few lines of text (the terminal and the Markdown share them)."""
    if agg["mota"] is None:
        return [f"{agg['scenes']} scene(s), none with people to score"]
    m, i = agg["mota"], agg["idf1"] or {"median": None, "p10": None, "min": None}
    return [f"{agg['scenes']} scene(s); worst: {agg['worst_scene']}",
            f"MOTA median {_num(m['median'])}, p10 {_num(m['p10'])}, min {_num(m['min'])}",
            f"IDF1 median {_num(i['median'])}, p10 {_num(i['p10'])}, min {_num(i['min'])}",
            f"switches per scene {agg['switches_per_scene']:.2f}; median worst σ "
            f"{_num(agg['worst_sigma_m_median'], '.1f', 100)} cm; median {agg['frame_sets_per_s_median']:.2f} "
            f"frame sets/s; render {_clock(agg['render_s'])}, tracking {_clock(agg['track_s'])}"]


BREAKDOWN_LABELS = (
    ("entry_missed_frames", "missed at entry (person-frames before the first match)"),
    ("never_matched_people", "people never matched"),
    ("late_people", f"late registrations (entry delay > {LATE_S:g} s)"),
    ("entry_delay_median", "entry delay, median (frames)"),
    ("entry_delay_max", "entry delay, max (frames)"),
    ("ghost_frames", "ghost track frames (false positives)"),
    ("pure_ghost_tracks", "pure ghost tracks (never matched)"),
    ("switches", "identity switches"),
    ("lost_frames", "lost (person-frames unmatched after the first match)"),
    ("displaced_frames", f"of the false positives: beside a person missed then (< {DISPLACED_M:g} m)"),
    ("still_missed_frames", f"of the misses: on the spot where first seen (< {STILL_M:g} m)"),
    ("edge_missed_frames", f"of the misses: at the tracking area's edge (< {EDGE_M:g} m)"),
)


def markdown(report: dict) -> str:
    """The report as Markdown: a row per scene, the aggregates, the breakdown, the skipped files."""
    lines = [f"# Accuracy of {report['suite']}", "",
             f"{report['date']}, commit {report['commit']}; {report['machine']}", "",
             "| scene | cameras | resolution | people | room (m) | frames | MOTA | IDF1 | switches | FP | FN "
             "| worst σ (cm) | frame sets/s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in report["scenes"]:
        room = " x ".join(f"{v:g}" for v in r["room_m"][:2])
        lines.append(f"| {r['name']} | {r['cameras']} | {r['resolution']} | {r['people']} | {room} | {r['frames']} "
                     f"| {_num(r['mota'])} | {_num(r['idf1'])} | {r['id_switches']} | {r['false_positives']} "
                     f"| {r['misses']} | {_num(r['worst_sigma_m'], '.1f', 100)} | {r['frame_sets_per_s']:.2f} |")
    lines += ["", "## Aggregates", ""] + [f"- {line}" for line in aggregate_lines(report["aggregates"])]
    lines += ["", "## Failures by kind", "", "| kind | count |", "|---|---|"]
    lines += [f"| {label} | {_num(report['breakdown'].get(key), 'g')} |" for key, label in BREAKDOWN_LABELS]
    if report["skipped"]:
        lines += ["", "## Skipped", ""] + [f"- {s['name']}: {s['error']}" for s in report["skipped"]]
    return "\n".join(lines) + "\n"


PLOTTED_FAILURES = (("entry_missed_frames", "missed at entry", "tab:orange"),
                    ("lost_frames", "lost after registration", "tab:red"),
                    ("ghost_frames", "ghost / phantom frames", "tab:purple"))


def plot_order(rows: list[dict]) -> list[dict]:
    """The rows worst MOTA first (scenes with nobody to score last)."""
    return sorted(rows, key=lambda r: (r["mota"] is None, r["mota"] if r["mota"] is not None else 0.0))


def plot(report: dict, path: Path) -> None:
    """``accuracy.png``: each scene's MOTA, worst first, against the bars (0.95 median, 0.90 10th
    percentile, 0.80 every scene), and below it the person-frames each kind of failure cost."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = plot_order(report["scenes"])
    x = np.arange(len(rows))
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(max(8.0, 0.32 * len(rows) + 2), 7), sharex=True,
                                      gridspec_kw={"height_ratios": [3, 2]})
    mota = np.array([r["mota"] if r["mota"] is not None else np.nan for r in rows])
    top.bar(x, np.clip(mota, -0.5, 1.0), color=np.where(mota >= 0.9, "tab:green", "tab:gray"))
    for level, style in ((0.95, "-"), (0.90, "--"), (0.80, ":")):
        top.axhline(level, color="black", lw=0.8, ls=style, label=f"MOTA {level:.2f}")
    top.set_ylim(-0.5, 1.02)
    top.set_ylabel("MOTA (clipped at -0.5)")
    agg = report["aggregates"]["mota"]
    top.set_title(f"{report['suite']} ({report['commit']}): {len(rows)} scenes\nMOTA median "
                  f"{_num(agg and agg['median'])}, p10 {_num(agg and agg['p10'])}, min {_num(agg and agg['min'])}",
                  fontsize=10)
    top.legend(loc="lower right", fontsize=8)
    base = np.zeros(len(rows))
    for key, label, colour in PLOTTED_FAILURES:
        values = np.array([r["breakdown"][key] for r in rows], float)
        bottom.bar(x, values, bottom=base, color=colour, label=label)
        base += values
    bottom.set_ylabel("person-frames")
    bottom.legend(loc="upper right", fontsize=8)
    bottom.set_xticks(x, [f"{r['name'].rsplit('_', 1)[-1]}\n{r['cameras']}c {r['people']}p" for r in rows], fontsize=7)
    bottom.set_xlabel("scene (cameras, people)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _positive(text: str) -> int:
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {n}")
    return n


def suite_arguments(argv, kind: str, description: str) -> tuple[argparse.Namespace, Path]:
    """A suite runner's command line (``python -m bench KIND``): --suite, --jobs, --out, --frames;
    and the output folder, by default ``runs/KIND/<suite name>``."""
    parser = argparse.ArgumentParser(prog=f"python -m bench {kind}", description=description)
    parser.add_argument("--suite", type=Path, required=True, help="folder of scenario TOML files")
    parser.add_argument("--jobs", type=_positive, default=1, help="scenes run in parallel processes (default 1)")
    parser.add_argument("--out", type=Path, help=f"output and cache folder (default runs/{kind}/<suite name>)")
    parser.add_argument("--frames", type=_positive, help="frames per scene (default: each scenario's own)")
    args = parser.parse_args(argv)
    return args, args.out or Path("runs") / kind / args.suite.resolve().name


def main(argv=None) -> int:
    args, out = suite_arguments(argv, "accuracy", __doc__.split("\n\n")[0])
    try:
        report = run_suite(args.suite, out, args.frames, args.jobs)
    except AccuracyError as exc:
        print(f"python -m bench accuracy: {exc}", file=sys.stderr)
        return 2
    print("\n".join(aggregate_lines(report["aggregates"])))
    print(f"wrote {out / 'accuracy.json'}, {out / 'accuracy.md'} and {out / 'accuracy.png'}")
    return 1 if report["skipped"] else 0
