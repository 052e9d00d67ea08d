"""Evaluation of tracks against ground truth on the floor plane (``mhtrack evaluate``).

Per frame, tracks are matched to ground-truth targets by their floor distance with CLEAR-MOT's
rule (keep last frame's pairs while within the gate, Hungarian assignment for the rest; gate 0.5 m
by default). py-motmetrics keeps the books (MOTA, MOTP, IDF1, switches); we hand it the distance
matrices ourselves, since its own distance helpers do not run on NumPy 2. Per target, the errors in
x and y of the matched track give the RMSE and standard deviation that the thesis reports
(Fig. 5.4), and one plot per target shows them; one summary figure holds a row per target, with
the frames of the run's events (light changes, background updates, losses, exits) marked (Fig. 5.8).
The same errors are also split along and across the person's direction of motion: a mean along it
is a track that trails or leads the person, a mean across it one pulled to a side (the identical
twins of §5.2.2 are pulled towards each other), which x and y mix as the person turns.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mhtrack.recorder import event_segments, recorded_lines


class EvaluationError(ValueError):
    """A ground-truth or track file is missing or malformed."""


def _read_columns(path: str | Path, names: tuple[str, ...], defaults: dict | None = None,
                  recording: bool = False) -> np.ndarray:
    """(N, len(names)) float64 of the named columns of a CSV with a header row (other columns
    ignored, blank lines skipped); a column named in ``defaults`` may be absent and takes its
    value. ``recording``: the file is one the recorder writes, whose torn last line is left out
    with a warning (:func:`mhtrack.recorder.recorded_lines`). Raises :class:`EvaluationError`
    naming the file (and line) for a missing column, a malformed row, a non-finite value or an
    unreadable file."""
    path = Path(path)
    defaults = defaults or {}
    try:
        lines = recorded_lines(path) if recording else path.read_text(encoding="utf-8").split("\n")
    except OSError as exc:
        raise EvaluationError(f"{path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise EvaluationError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    reader = csv.reader(lines)
    header = [h.strip() for h in next(reader, [])]
    missing = [c for c in names if c not in header and c not in defaults]
    if missing:
        raise EvaluationError(f"{path}: header lacks {', '.join(missing)} (got {','.join(header)})")
    present = [c for c in names if c in header]
    cols = [header.index(c) for c in present]
    rows = []
    for lineno, row in enumerate(reader, start=2):
        if not row:
            continue
        try:
            values = dict(zip(present, (float(row[c]) for c in cols)))
        except (ValueError, IndexError):
            raise EvaluationError(f"{path}:{lineno}: malformed row {row!r}") from None
        rows.append([values.get(c, defaults.get(c)) for c in names])
    data = np.array(rows, dtype=np.float64).reshape(-1, len(names))
    if not np.all(np.isfinite(data)):
        raise EvaluationError(f"{path}: non-finite values")
    return data


def read_positions(path: str | Path) -> np.ndarray:
    """Read a CSV with header ``frame,id,x,y,z`` (more columns may follow), such as ground truth;
    a recording's ``tracks.csv`` is :func:`read_tracks`'s.

    Returns:
        (N, 5) float64 array of frame, id, x, y, z (metres), sorted by frame then id.
    """
    data = _read_columns(path, ("frame", "id", "x", "y", "z"))
    return data[np.lexsort((data[:, 1], data[:, 0]))]


def read_tracks(path: str | Path, segment: int | None = None) -> tuple[np.ndarray, int]:
    """A recording's ``tracks.csv`` as :func:`read_positions` reads a CSV, for one segment
    (:mod:`mhtrack.recorder`): the frame numbers start again with each pass of the source, so two
    passes are never scored as one. A torn last line is left out with a warning.

    Args:
        segment: the segment to read; None: the file's only one (without a ``segment`` column,
            every row is segment 0).
    Returns:
        (N, 5) float64 frame, id, x, y, z (metres) of the segment, sorted by frame then id; and
        the segment's number.
    Raises:
        EvaluationError: several segments and none chosen, or a segment chosen that has no rows.
    """
    data = _read_columns(path, ("frame", "id", "x", "y", "z", "segment"), {"segment": 0}, recording=True)
    segments = sorted({int(s) for s in data[:, 5]})
    if segment is None:
        if len(segments) > 1:
            raise EvaluationError(f"{path}: holds {len(segments)} segments ({', '.join(map(str, segments))}: "
                                  "passes of the source, each from its first frame); choose one "
                                  "(evaluate --segment)")
        segment = segments[0] if segments else 0
    elif segment not in segments:
        raise EvaluationError(f"{path}: no rows of segment {segment} (it has rows of "
                              f"{', '.join(map(str, segments)) or 'none'})")
    data = data[data[:, 5] == segment, :5]
    return data[np.lexsort((data[:, 1], data[:, 0]))], segment


def read_ground_truth(folder: str | Path) -> np.ndarray | None:
    """The rows of a source folder's ``gt.csv`` (simulator output) as :func:`read_positions`
    gives them; None where there is none or it is unreadable (a source of one's own cameras)."""
    path = Path(folder) / "gt.csv"
    if not path.is_file():
        return None
    try:
        return read_positions(path)
    except EvaluationError:
        return None


def within_area(rows: np.ndarray, area, x_column: int = 2) -> np.ndarray:
    """The rows whose floor position (columns ``x_column`` and the next: x, y of frame, id, x, y, z
    by default; 1 for detections' frame, x, y, score) lies in ``area`` (xmin, ymin, xmax, ymax):
    people outside the tracking area are neither to be tracked nor counted."""
    x0, y0, x1, y1 = area
    x, y = rows[:, x_column], rows[:, x_column + 1]
    return rows[(x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)]


def floor_distances(gt_xy: np.ndarray, track_xy: np.ndarray, gate_m: float) -> np.ndarray:
    """(G, T) Euclidean floor distances in metres; NaN where beyond the gate (no match allowed)."""
    d = np.linalg.norm(np.asarray(gt_xy)[:, None, :2] - np.asarray(track_xy)[None, :, :2], axis=2)
    d[d > gate_m] = np.nan
    return d.reshape(len(gt_xy), len(track_xy))


def accumulate(frames):
    """A py-motmetrics accumulator fed with ``(frame, gt_ids, track_ids, distances)`` per frame."""
    import motmetrics as mm
    acc = mm.MOTAccumulator(auto_id=False)
    for frame, gt_ids, track_ids, dist in frames:
        acc.update(list(map(int, gt_ids)), list(map(int, track_ids)), dist, frameid=int(frame))
    return acc


_SUMMARY = {"mota": "mota", "motp": "motp", "idf1": "idf1", "id_switches": "num_switches",
            "false_positives": "num_false_positives", "misses": "num_misses",
            "fragmentations": "num_fragmentations", "mostly_tracked": "mostly_tracked",
            "mostly_lost": "mostly_lost", "gt_targets": "num_unique_objects", "matches": "num_matches",
            "precision": "precision", "recall": "recall"}


def summarise(accs, names) -> dict[str, dict[str, float]]:
    """CLEAR-MOT and identity metrics per accumulator, plus ``OVERALL`` when there are several."""
    import motmetrics as mm
    mh = mm.metrics.create()
    table = mh.compute_many(accs, metrics=list(_SUMMARY.values()), names=list(names),
                            generate_overall=len(accs) > 1)
    return {name: {k: float(table.loc[name, v]) for k, v in _SUMMARY.items()} for name in table.index}


MOVING_M_PER_FRAME = 0.004  # a person who moves less between frames (0.1 m/s at 25 fps) has no direction


def motion_directions(frames: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(F, 2) unit direction of motion at each frame, from the positions one frame before and one
    after (central difference); NaN where either is missing or the person moves less than
    ``MOVING_M_PER_FRAME`` per frame.

    Args:
        frames: (F,) int, increasing; xy: (F, 2) floor positions, metres.
    """
    out = np.full((len(frames), 2), np.nan)
    if len(frames) < 3:
        return out
    both = (frames[2:] - frames[:-2]) == 2
    step = (xy[2:] - xy[:-2]) / 2.0
    speed = np.hypot(step[:, 0], step[:, 1])
    ok = both & (speed >= MOVING_M_PER_FRAME)
    out[1:-1][ok] = step[ok] / speed[ok, None]
    return out


@dataclass
class TargetErrors:
    """Per ground-truth target: its frames, true and matched track positions (NaN where unmatched)."""

    gt_id: int
    frames: np.ndarray      # (F,) int
    truth_xy: np.ndarray    # (F, 2) metres
    track_xy: np.ndarray    # (F, 2) metres, NaN where no track was matched
    track_ids: np.ndarray   # (F,) int, -1 where unmatched

    def summary(self) -> dict:
        err = self.track_xy - self.truth_xy
        ok = np.isfinite(err[:, 0])
        e = err[ok]
        out = {"gt_id": int(self.gt_id), "frames": int(len(self.frames)), "matched_frames": int(ok.sum()),
               "track_ids": sorted({int(i) for i in self.track_ids[ok]})}
        if ok.any():
            out.update(rmse_x_m=float(np.sqrt(np.mean(e[:, 0] ** 2))), rmse_y_m=float(np.sqrt(np.mean(e[:, 1] ** 2))),
                       std_x_m=float(np.std(e[:, 0])), std_y_m=float(np.std(e[:, 1])),
                       mean_x_m=float(np.mean(e[:, 0])), mean_y_m=float(np.mean(e[:, 1])))
        else:
            out.update(rmse_x_m=None, rmse_y_m=None, std_x_m=None, std_y_m=None, mean_x_m=None, mean_y_m=None)
        # along > 0: ahead of the person; across > 0: to the person's left
        u = motion_directions(self.frames, self.truth_xy)
        moving = ok & np.isfinite(u[:, 0])
        along = np.sum(err[moving] * u[moving], axis=1)
        across = err[moving, 1] * u[moving, 0] - err[moving, 0] * u[moving, 1]
        out["moving_frames"] = int(moving.sum())
        for name, v in (("along", along), ("across", across)):
            out[f"{name}_mean_m"] = float(np.mean(v)) if v.size else None
            out[f"{name}_std_m"] = float(np.std(v)) if v.size else None
        return out


def match(gt: np.ndarray, tracks: np.ndarray, gate_m: float = 0.5) -> tuple[object, dict[tuple[int, int], int]]:
    """Match tracks to ground truth frame by frame (CLEAR-MOT's rule, see the module docstring).

    Args:
        gt, tracks: (N, 5) arrays of frame, id, x, y, z as :func:`read_positions` returns.
        gate_m: largest floor distance of a match, metres.
    Returns:
        acc: the py-motmetrics accumulator (its ``mot_events`` hold MATCH, SWITCH, MISS, FP rows).
        pairs: ``{(frame, gt_id): track_id}`` of every matched pair (MATCH or SWITCH).
    """
    frames = np.union1d(gt[:, 0], tracks[:, 0]).astype(int)
    g_by_f = {f: gt[gt[:, 0] == f] for f in np.unique(gt[:, 0]).astype(int)}
    t_by_f = {f: tracks[tracks[:, 0] == f] for f in np.unique(tracks[:, 0]).astype(int)}
    empty = np.empty((0, 5))

    def per_frame():
        for f in frames:
            g, t = g_by_f.get(f, empty), t_by_f.get(f, empty)
            yield f, g[:, 1], t[:, 1], floor_distances(g[:, 2:4], t[:, 2:4], gate_m)

    acc = accumulate(per_frame())
    matched = acc.mot_events[acc.mot_events.Type.isin(["MATCH", "SWITCH"])]
    pairs = {(int(fr), int(o)): int(h) for (fr, _), o, h in zip(matched.index, matched.OId, matched.HId)}
    return acc, pairs


def evaluate(gt: np.ndarray, tracks: np.ndarray, gate_m: float = 0.5) -> tuple[dict, list[TargetErrors]]:
    """Match tracks to ground truth per frame (:func:`match`) and compute the metrics.

    Args:
        gt, tracks: (N, 5) arrays of frame, id, x, y, z as :func:`read_positions` returns.
        gate_m: largest floor distance of a match, metres.
    Returns:
        metrics: dict with mota, motp_m (mean matched distance, m), idf1, id_switches,
            false_positives, misses, rmse_m and ``targets`` (one :meth:`TargetErrors.summary` each).
        per_target: the :class:`TargetErrors` behind the per-target figures.
    """
    acc, pairs = match(gt, tracks, gate_m)
    metrics = summarise([acc], ["run"])["run"]
    t_by_f = {f: tracks[tracks[:, 0] == f] for f in np.unique(tracks[:, 0]).astype(int)}

    per_target, sq = [], []
    for gid in np.unique(gt[:, 1]).astype(int):
        rows = gt[gt[:, 1] == gid]
        fr = rows[:, 0].astype(int)
        track_xy = np.full((len(rows), 2), np.nan)
        track_ids = np.full(len(rows), -1)
        for i, f in enumerate(fr):
            hid = pairs.get((f, gid))
            if hid is not None:
                t = t_by_f[f]
                track_xy[i] = t[t[:, 1] == hid][0, 2:4]
                track_ids[i] = hid
        te = TargetErrors(gid, fr, rows[:, 2:4], track_xy, track_ids)
        per_target.append(te)
        ok = track_ids >= 0
        sq.append(np.sum((track_xy[ok] - rows[ok, 2:4]) ** 2, axis=1))
    sq_all = np.concatenate(sq) if sq else np.empty(0)
    out = {
        "mota": metrics["mota"], "motp_m": metrics["motp"], "idf1": metrics["idf1"],
        "id_switches": int(metrics["id_switches"]), "false_positives": int(metrics["false_positives"]),
        "misses": int(metrics["misses"]), "fragmentations": int(metrics["fragmentations"]),
        "matches": int(metrics["matches"]), "gt_targets": int(metrics["gt_targets"]),
        "precision": metrics["precision"], "recall": metrics["recall"],
        "rmse_m": float(np.sqrt(sq_all.mean())) if sq_all.size else None,
        "gate_m": gate_m, "targets": [t.summary() for t in per_target],
    }
    return out, per_target


def read_detections(path: str | Path) -> np.ndarray:
    """Read ``mhtrack detect``'s CSV (header ``frame,x,y,score``; without a score column each
    detection scores 1): (D, 4) float64 frame, x, y (metres), score, sorted by frame."""
    data = _read_columns(path, ("frame", "x", "y", "score"), {"score": 1.0})
    return data[np.argsort(data[:, 0], kind="stable")]


def detection_metrics(gt: np.ndarray, detections: np.ndarray, gate_m: float = 0.5) -> dict:
    """Detection metrics as on Wildtrack, frame by frame, with no identities: each frame's
    detections are assigned to its people by the Hungarian method on floor distance, a pair
    farther than ``gate_m`` is no match.

    Args:
        gt: (N, 5) frame, id, x, y, z (:func:`read_positions`).
        detections: (D, 4) frame, x, y, score (:func:`read_detections`). Every frame of either
            is scored: a detection in a frame where nobody is is a false positive.
    Returns:
        moda = 1 - (misses + false positives) / people, modp = the mean of 1 - d / gate_m over
        the matches, precision, recall, and the counts (matches, false_positives, misses,
        people: person-frames, frames).
    """
    from scipy.optimize import linear_sum_assignment
    frames = np.union1d(gt[:, 0], detections[:, 0])
    det_by_frame = {f: detections[detections[:, 0] == f, 1:3] for f in np.unique(detections[:, 0])}
    matches = false_positives = misses = 0
    closeness = 0.0
    for f in frames:
        people = gt[gt[:, 0] == f, 2:4]
        found = det_by_frame.get(f, np.empty((0, 2)))
        matched = np.empty(0)
        if len(people) and len(found):
            d = np.linalg.norm(people[:, None] - found[None], axis=2)
            rows, cols = linear_sum_assignment(np.where(d <= gate_m, d, gate_m * 1e6))
            matched = d[rows, cols][d[rows, cols] <= gate_m]
        matches += len(matched)
        closeness += float(np.sum(1.0 - matched / gate_m))
        false_positives += len(found) - len(matched)
        misses += len(people) - len(matched)
    people = matches + misses
    return {"moda": 1.0 - (misses + false_positives) / people if people else None,
            "modp": closeness / matches if matches else None,
            "precision": matches / (matches + false_positives) if matches + false_positives else None,
            "recall": matches / people if people else None,
            "matches": matches, "false_positives": false_positives, "misses": misses,
            "people": people, "frames": int(len(frames)), "gate_m": gate_m}


def format_detection_summary(metrics: dict) -> str:
    """One line for the terminal."""
    def f(key):
        return "n/a" if metrics[key] is None else f"{metrics[key]:.3f}"
    return (f"MODA {f('moda')}  MODP {f('modp')}  precision {f('precision')}  recall {f('recall')}  "
            f"({metrics['matches']} matched, {metrics['false_positives']} FP, {metrics['misses']} misses "
            f"of {metrics['people']} person-frames in {metrics['frames']} frames)")


def error_series(te: TargetErrors) -> dict:
    """What the plots of a target draw: ``frames`` (F,), ``truth`` and ``track`` (F, 2) m (NaN where
    unmatched), ``error`` = track - truth (F, 2) m, and ``std_m`` (std x, std y) of the matched
    frames' errors (None when never matched), the numbers :meth:`TargetErrors.summary` reports."""
    s = te.summary()
    std = None if s["std_x_m"] is None else (s["std_x_m"], s["std_y_m"])
    return {"frames": te.frames, "truth": te.truth_xy, "track": te.track_xy, "error": te.track_xy - te.truth_xy,
            "std_m": std, "matched_frames": s["matched_frames"]}


# event type -> (label, colour) of the vertical lines in the summary figure; the events with an
# ``id`` (a track's) go on the row of the target that track was matched to, the others on every row
EVENT_MARKS = {"lighting_change": ("light change", "tab:orange"),
               "background_update": ("background update", "tab:green"),
               "camera_problem": ("camera problem", "tab:brown"),
               "target_registered": ("target registered", "tab:cyan"),
               "target_lost": ("target lost", "black"),
               "target_merged": ("target merged", "tab:gray"),
               "target_exited": ("target exited", "tab:purple")}


def read_events(path: str | Path, segment: int | None = None) -> list[dict]:
    """The events of a run (``RUN/events.jsonl``: one JSON object with ``type`` and ``frame`` a
    line), all of them, or those of one ``segment`` (:func:`mhtrack.recorder.event_segments`). A
    torn last line is left out with a warning."""
    path = Path(path)
    try:
        lines = recorded_lines(path)
    except OSError as exc:
        raise EvaluationError(f"{path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise EvaluationError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    events = []
    for lineno, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            e = json.loads(line)
        except json.JSONDecodeError:
            e = None
        if not isinstance(e, dict) or not isinstance(e.get("type"), str) or not isinstance(e.get("frame"), int):
            raise EvaluationError(f"{path}:{lineno}: not an event (a JSON object with type and frame)")
        events.append(e)
    return [e for s, e in event_segments(events) if segment is None or s == segment]


def event_marks(events) -> list[tuple[int, str, str]]:
    """(frame, label, colour) of the events worth a vertical line, one per kind and frame (a light
    change seen by four cameras in one frame is one line)."""
    marks = {(int(e["frame"]), *EVENT_MARKS[e["type"]]) for e in events if e.get("type") in EVENT_MARKS}
    return sorted(marks)


def target_event_marks(events, per_target: list[TargetErrors]) -> list[list[tuple[int, str, str]]]:
    """The :func:`event_marks` of each target's row of trajectories.png, in ``per_target``'s order:
    the events of a track (with an ``id``: registered, lost, exited) on the rows of the targets
    that track was ever matched to, and only there (a false track's on none); the events of the
    whole run (no ``id``: light changes, background updates, camera problems) on every row."""
    rows = []
    for te in per_target:
        mine = {int(i) for i in te.track_ids[te.track_ids >= 0]}
        rows.append(event_marks([e for e in events if e.get("id") is None
                                 or (isinstance(e["id"], int) and e["id"] in mine)]))
    return rows


def mark_events(ax, marks, labelled: set) -> None:
    """Vertical lines at ``marks`` (frame, label, colour) on ``ax``; a label not yet in ``labelled``
    goes into the legend once (and is added to it). A run of one kind on consecutive frames (a
    camera that fails for a while) is one line at its start and a shaded span to its end."""
    for first, last, label, colour in _runs(marks):
        ax.axvline(first, color=colour, lw=0.8, ls="--", label=None if label in labelled else label)
        if last > first:
            ax.axvspan(first, last, color=colour, alpha=0.15, lw=0)
        labelled.add(label)


def _runs(marks) -> list[tuple[int, int, str, str]]:
    """(first, last, label, colour) of each run of ``marks`` of one kind on consecutive frames."""
    runs: list[tuple[int, int, str, str]] = []
    for frame, label, colour in sorted(set(marks), key=lambda m: (m[1], m[2], m[0])):
        if runs and runs[-1][2:] == (label, colour) and frame == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], int(frame), label, colour)
        else:
            runs.append((int(frame), int(frame), label, colour))
    return sorted(runs)


def _draw_target(axes, te: TargetErrors, marks=()) -> None:
    """X, Y of track and truth, and the errors with their standard deviations, on three axes."""
    s = error_series(te)
    for ax, k, label in ((axes[0], 0, "X"), (axes[1], 1, "Y")):
        ax.plot(s["frames"], s["truth"][:, k], color="tab:blue", lw=1.5, label="ground truth")
        ax.plot(s["frames"], s["track"][:, k], color="tab:red", lw=1.0, label="tracked")
        ax.set(xlabel="frame", ylabel=f"{label} (m)", title=f"target {te.gt_id}: {label}")
    axes[2].axhline(0, color="0.6", lw=0.8)
    if s["std_m"] is not None:
        sx, sy = s["std_m"]
        axes[2].plot(s["frames"], s["error"][:, 0], color="tab:blue", lw=1.0, label=f"X error, std {100 * sx:.1f} cm")
        axes[2].plot(s["frames"], s["error"][:, 1], color="tab:red", lw=1.0, label=f"Y error, std {100 * sy:.1f} cm")
    axes[2].set(xlabel="frame", ylabel="error (m)", title=f"target {te.gt_id}: error "
                f"({s['matched_frames']}/{len(s['frames'])} frames matched)")
    for k, ax in enumerate(axes):
        mark_events(ax, marks, set() if k == 0 else {m[1] for m in marks})  # the events named once a row
        ax.legend(loc="best", fontsize=7)
    axes[2].set_xlim(axes[0].get_xlim())  # the errors over the same frames, where unmatched too


def plot_target(te: TargetErrors, path: str | Path) -> None:
    """One figure like the thesis's Fig. 5.4: X and Y of track and truth over frames, and the
    error in X and Y with its standard deviation."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.4), constrained_layout=True)
    _draw_target(axes, te)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_trajectories(per_target: list[TargetErrors], path: str | Path, events=()) -> None:
    """The summary figure like the thesis's Fig. 5.8: one row per target (X, Y, errors), the
    frames of ``events`` as vertical lines: a track's events on its target's row only, the run's
    on every row (see :func:`target_event_marks`)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = max(1, len(per_target))
    fig, axes = plt.subplots(rows, 3, figsize=(13, 3.0 * rows), constrained_layout=True, squeeze=False)
    for row, te, marks in zip(axes, per_target, target_event_marks(events, per_target)):
        _draw_target(row, te, marks)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_report(metrics: dict, per_target: list[TargetErrors], out_dir: str | Path, events=()) -> Path:
    """Write ``metrics.json``, ``target_<id>.png`` per target and ``trajectories.png`` (all targets,
    ``events`` marked) into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "metrics.json"
    path.write_text(json.dumps(metrics, indent=1), encoding="utf-8")
    for te in per_target:
        plot_target(te, out / f"target_{te.gt_id}.png")
    plot_trajectories(per_target, out / "trajectories.png", events)
    return path


def format_summary(metrics: dict) -> str:
    """A few lines for the terminal."""
    lines = [f"MOTA {metrics['mota']:.3f}  MOTP {100 * metrics['motp_m']:.1f} cm  IDF1 {metrics['idf1']:.3f}  "
             f"ID switches {metrics['id_switches']}  FP {metrics['false_positives']}  misses {metrics['misses']}"]
    for t in metrics["targets"]:
        if t["std_x_m"] is None:
            lines.append(f"  target {t['gt_id']}: never matched ({t['frames']} frames)")
        else:
            way = ""
            if t.get("along_mean_m") is not None:
                way = (f" (along the way mean {100 * t['along_mean_m']:+.1f} std {100 * t['along_std_m']:.1f}, "
                       f"across {100 * t['across_mean_m']:+.1f} std {100 * t['across_std_m']:.1f} cm)")
            lines.append(f"  target {t['gt_id']}: std x {100 * t['std_x_m']:.1f} cm, y {100 * t['std_y_m']:.1f} cm; "
                         f"rmse x {100 * t['rmse_x_m']:.1f} cm, y {100 * t['rmse_y_m']:.1f} cm; "
                         f"{t['matched_frames']}/{t['frames']} frames, tracks {t['track_ids']}{way}")
    return "\n".join(lines)
