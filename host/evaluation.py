"""Evaluation of tracks against ground truth on the floor plane (``mhtrack evaluate``).

Per frame, tracks are matched to ground-truth targets by their floor distance with CLEAR-MOT's
rule (keep last frame's pairs while within the gate, Hungarian assignment for the rest; gate 0.5 m
by default). py-motmetrics keeps the books (MOTA, MOTP, IDF1, switches); we hand it the distance
matrices ourselves, since its own distance helpers do not run on NumPy 2. Per target, the errors in
x and y of the matched track give the RMSE and standard deviation that the thesis reports
(Fig. 5.4), and one plot per target shows them.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np


class EvaluationError(ValueError):
    """A ground-truth or track file is missing or malformed."""


def read_positions(path: str | Path) -> np.ndarray:
    """Read a CSV with header ``frame,id,x,y,z`` (more columns may follow).

    Returns:
        (N, 5) float64 array of frame, id, x, y, z (metres), sorted by frame then id.
    """
    path = Path(path)
    try:
        with path.open(newline="") as fh:
            reader = csv.reader(fh)
            header = [h.strip() for h in next(reader, [])]
            missing = [c for c in ("frame", "id", "x", "y", "z") if c not in header]
            if missing:
                raise EvaluationError(f"{path}: header lacks {', '.join(missing)} (got {','.join(header)})")
            cols = [header.index(c) for c in ("frame", "id", "x", "y", "z")]
            rows = []
            for lineno, row in enumerate(reader, start=2):
                if not row:
                    continue
                try:
                    rows.append([float(row[c]) for c in cols])
                except (ValueError, IndexError):
                    raise EvaluationError(f"{path}:{lineno}: malformed row {row!r}") from None
    except OSError as exc:
        raise EvaluationError(f"{path}: cannot read ({exc.strerror})") from None
    data = np.array(rows, dtype=np.float64).reshape(-1, 5)
    if not np.all(np.isfinite(data)):
        raise EvaluationError(f"{path}: non-finite values")
    return data[np.lexsort((data[:, 1], data[:, 0]))]


def within_area(rows: np.ndarray, area) -> np.ndarray:
    """The rows (frame, id, x, y, z) whose floor position lies in ``area`` (xmin, ymin, xmax, ymax):
    people outside the tracking area are neither to be tracked nor counted."""
    x0, y0, x1, y1 = area
    keep = (rows[:, 2] >= x0) & (rows[:, 2] <= x1) & (rows[:, 3] >= y0) & (rows[:, 3] <= y1)
    return rows[keep]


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
        return out


def evaluate(gt: np.ndarray, tracks: np.ndarray, gate_m: float = 0.5) -> tuple[dict, list[TargetErrors]]:
    """Match tracks to ground truth per frame and compute the metrics.

    Args:
        gt, tracks: (N, 5) arrays of frame, id, x, y, z as :func:`read_positions` returns.
        gate_m: largest floor distance of a match, metres.
    Returns:
        metrics: dict with mota, motp_m (mean matched distance, m), idf1, id_switches,
            false_positives, misses, rmse_m and ``targets`` (one :meth:`TargetErrors.summary` each).
        per_target: the :class:`TargetErrors` behind the per-target figures.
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
    metrics = summarise([acc], ["run"])["run"]
    matched = acc.mot_events[acc.mot_events.Type.isin(["MATCH", "SWITCH"])]
    pairs = {(int(fr), int(o)): int(h) for (fr, _), o, h in zip(matched.index, matched.OId, matched.HId)}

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


def plot_target(te: TargetErrors, path: str | Path) -> None:
    """One figure like the thesis's Fig. 5.4: X and Y of track and truth over frames, and the
    error in X and Y with its standard deviation."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    s = te.summary()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.4), constrained_layout=True)
    for ax, k, label in ((axes[0], 0, "X"), (axes[1], 1, "Y")):
        ax.plot(te.frames, te.truth_xy[:, k], color="tab:blue", lw=1.5, label="ground truth")
        ax.plot(te.frames, te.track_xy[:, k], color="tab:red", lw=1.0, label="tracked")
        ax.set(xlabel="frame", ylabel=f"{label} (m)", title=f"target {te.gt_id}: {label}")
        ax.legend(loc="best", fontsize=8)
    err = te.track_xy - te.truth_xy
    axes[2].axhline(0, color="0.6", lw=0.8)
    if s["std_x_m"] is not None:
        axes[2].plot(te.frames, err[:, 0], color="tab:blue", lw=1.0, label=f"X error, std {100 * s['std_x_m']:.1f} cm")
        axes[2].plot(te.frames, err[:, 1], color="tab:red", lw=1.0, label=f"Y error, std {100 * s['std_y_m']:.1f} cm")
        axes[2].legend(loc="best", fontsize=8)
    axes[2].set(xlabel="frame", ylabel="error (m)", title=f"target {te.gt_id}: error "
                f"({s['matched_frames']}/{s['frames']} frames matched)")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_report(metrics: dict, per_target: list[TargetErrors], out_dir: str | Path) -> Path:
    """Write ``metrics.json`` and ``target_<id>.png`` per target into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "metrics.json"
    path.write_text(json.dumps(metrics, indent=1))
    for te in per_target:
        plot_target(te, out / f"target_{te.gt_id}.png")
    return path


def format_summary(metrics: dict) -> str:
    """A few lines for the terminal."""
    lines = [f"MOTA {metrics['mota']:.3f}  MOTP {100 * metrics['motp_m']:.1f} cm  IDF1 {metrics['idf1']:.3f}  "
             f"ID switches {metrics['id_switches']}  FP {metrics['false_positives']}  misses {metrics['misses']}"]
    for t in metrics["targets"]:
        if t["std_x_m"] is None:
            lines.append(f"  target {t['gt_id']}: never matched ({t['frames']} frames)")
        else:
            lines.append(f"  target {t['gt_id']}: std x {100 * t['std_x_m']:.1f} cm, y {100 * t['std_y_m']:.1f} cm; "
                         f"rmse x {100 * t['rmse_x_m']:.1f} cm, y {100 * t['rmse_y_m']:.1f} cm; "
                         f"{t['matched_frames']}/{t['frames']} frames, tracks {t['track_ids']}")
    return "\n".join(lines)
