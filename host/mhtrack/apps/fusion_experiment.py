"""``mhtrack experiment-fusion``: the thesis's §5.5 experiment in one command.

A light-drop sequence (by default the §5.3.1 scenario: two people, the lamps drop to the
insufficient class at frame 1000) is rendered with the simulator and tracked twice: with fusion
(the rule table of §4.6) and with colour only (fusion off, fixed W_col = 1, W_flow = 0; the flow is
still computed, so that its distances are recorded all the same). The tracker is not changed: a
wrapper of the pipeline's observer records, for every target and frame, the colour and flow
distances of every hypothesis in every view, with the views and weights the tracker used.

Written into ``OUT``::

    sim/                          the rendering (unless --input names one)
    fusion/, colour/              per mode: the run (tracks.csv, events.jsonl, timings.json),
                                  hypotheses.npz (the recorded distances), likelihood.csv
                                  (per target and frame: mean distances and log-likelihoods),
                                  eval/ (metrics.json, trajectories.png like Fig. 5.8)
    likelihood.png                like Fig. 5.13: distances and likelihoods with and without
                                  fusion, in a good-light and a bad-light stretch (fusion run)
    weights.png                   like Fig. 5.14/5.15: per target W_col, W_flow, speed, heading,
                                  position over time, light changes and background updates marked
    summary.json                  per mode: error std / rmse per target, losses (target_lost),
                                  exits (target_exited: a track that drifts out of the area),
                                  id switches, MOTA, over the whole sequence and after the drop

The likelihood of a target in a frame is the mean likelihood of its hypotheses (the marginal
likelihood of the frame), mean_p exp(-sum_m d_pm^2 / lambda) over its (resampled, so equally
weighted) hypotheses p and the views m it was measured in (Eq. 3.13), with d = W_col B + W_flow F (Eq. 3.12): "with fusion" the
weights the fusion run used, "colour only" W = (1, 0), both on the same recorded distances.
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import numpy as np

from mhtrack.tracking.filters import fused_distance

DEFAULT_SCENARIO = "s5_3_1_light_drop"
MODES = {"fusion": "fusion on", "colour": "colour only"}
STRETCH_FRAMES = 100  # frames of each lighting stretch in likelihood.png
LIKELIHOOD_HEADER = ("frame", "id", "w_colour", "w_flow", "views", "colour_distance", "flow_distance",
                     "log_likelihood_fused", "log_likelihood_colour")


class RecordingObserver:
    """The pipeline's observer, passed through, with every ``distances`` call recorded.

    Args:
        inner: the observer the tracker would have used.
        frame: the frame being tracked.
        tracker: the :class:`mhtrack.tracking.tracker.Tracker` (its targets, in the order the
            observer's ``owner`` indices count them, hold the weights in use).
        sink: list that receives one dict per target: ``frame``, ``id``, ``weights`` (W_col,
            W_flow), ``views`` (M,) bool, ``particles`` (n, 3) float32 hypothesis positions (m),
            ``colour`` and ``flow`` (n, M) float32 distances.
    """

    def __init__(self, inner, frame: int, tracker, sink: list):
        self.inner, self.frame, self.tracker, self.sink = inner, frame, tracker, sink

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def distances(self, particles, owner, velocities, references, views, **kwargs):
        colour, flow = self.inner.distances(particles, owner, velocities, references, views, **kwargs)
        targets = list(self.tracker.targets.values())
        if len(targets) != len(references):
            raise RuntimeError(f"the tracker measured {len(references)} targets but holds {len(targets)}")
        for i, t in enumerate(targets):
            sel = owner == i
            self.sink.append({"frame": self.frame, "id": t.id, "weights": tuple(float(w) for w in t.weights),
                              "views": np.array(views[i], bool),
                              "particles": np.asarray(particles, np.float32)[sel],
                              "colour": colour[sel].astype(np.float32),
                              "flow": flow[sel].astype(np.float32)})
        return colour, flow


def log_mean_likelihood(colour: np.ndarray, flow: np.ndarray, views: np.ndarray, weights, lam: float) -> float:
    """log mean_p exp(-sum_{m in views} (W_col B_pm + W_flow F_pm)^2 / lambda) of one target's
    hypotheses: colour, flow (n, M) distances, views (M,) bool. NaN without a view."""
    if not views.any():
        return float("nan")
    d = fused_distance(colour.astype(np.float64), flow.astype(np.float64), *weights)
    log_lik = -np.sum(d[:, views] ** 2, axis=1) / lam
    top = log_lik.max()
    return float(top + np.log(np.mean(np.exp(log_lik - top))))


def mean_distance(distances: np.ndarray, views: np.ndarray) -> float:
    """Mean over hypotheses of the RMS over the measured views of (n, M) distances; NaN without a view."""
    if not views.any():
        return float("nan")
    return float(np.mean(np.sqrt(np.mean(distances[:, views].astype(np.float64) ** 2, axis=1))))


def record_rows(records: list, lam: float) -> list[dict]:
    """One row of :data:`LIKELIHOOD_HEADER` per recorded target and frame."""
    rows = []
    for r in records:
        v = r["views"]
        rows.append({"frame": r["frame"], "id": r["id"], "w_colour": r["weights"][0], "w_flow": r["weights"][1],
                     "views": int(v.sum()), "colour_distance": mean_distance(r["colour"], v),
                     "flow_distance": mean_distance(r["flow"], v),
                     "log_likelihood_fused": log_mean_likelihood(r["colour"], r["flow"], v, r["weights"], lam),
                     "log_likelihood_colour": log_mean_likelihood(r["colour"], r["flow"], v, (1.0, 0.0), lam)})
    return rows


def save_records(records: list, path: Path) -> None:
    """The recorded distances as ``hypotheses.npz``: per record ``frame``, ``id``, ``weights`` (K, 2),
    ``views`` (K, M), ``count`` (K,) hypotheses; ``particles`` (sum of counts, 3), ``colour`` and
    ``flow`` (sum of counts, M) float32 in record order."""
    m = len(records[0]["views"]) if records else 0
    np.savez_compressed(
        path, frame=np.array([r["frame"] for r in records], np.int64), id=np.array([r["id"] for r in records], np.int64),
        weights=np.array([r["weights"] for r in records], np.float64).reshape(-1, 2),
        views=np.array([r["views"] for r in records], bool).reshape(-1, m),
        count=np.array([len(r["colour"]) for r in records], np.int64),
        particles=np.concatenate([r["particles"] for r in records]) if records else np.zeros((0, 3), np.float32),
        colour=np.concatenate([r["colour"] for r in records]) if records else np.zeros((0, m), np.float32),
        flow=np.concatenate([r["flow"] for r in records]) if records else np.zeros((0, m), np.float32))


def load_records(path) -> list[dict]:
    """The records of :func:`save_records` back."""
    with np.load(path) as npz:
        z = {k: npz[k] for k in npz.files}  # each access of an npz member decompresses it anew
    ends = np.cumsum(z["count"])
    out = []
    for k, end in enumerate(ends):
        start = end - z["count"][k]
        out.append({"frame": int(z["frame"][k]), "id": int(z["id"][k]),
                    "weights": tuple(float(w) for w in z["weights"][k]), "views": z["views"][k],
                    "particles": z["particles"][start:end], "colour": z["colour"][start:end],
                    "flow": z["flow"][start:end]})
    return out


def light_drop_frame(sim: Path) -> int | None:
    """The first frame whose true lighting class (``SIM/lighting.csv``) differs from the first
    frame's in some camera; None if the light never changes class."""
    first: dict[str, str] = {}
    with open(sim / "lighting.csv", newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            cam, label = row["camera"], row["label"]
            if first.setdefault(cam, label) != label:
                return int(row["frame"])
    return None


def mode_config(cfg, mode: str):
    """The configuration of a mode: ``fusion`` (the rule table) or ``colour`` (fusion off, fixed
    W_col = 1, W_flow = 0); the flow is computed in both."""
    from mhtrack.config import from_dict, to_dict
    data = to_dict(cfg)
    data["flow"]["enabled"] = True
    data["fusion"]["enabled"] = mode == "fusion"
    if mode == "colour":
        data["fusion"]["fixed_w_colour"], data["fusion"]["fixed_w_flow"] = 1.0, 0.0
    return from_dict(data, f"{mode} run")


def track_mode(sim: Path, cfg, out: Path, frames: int | None, label: str, progress: bool) -> int:
    """Track ``sim`` with ``cfg`` into the run folder ``out`` (``mhtrack.apps.track.run``), recording the
    hypotheses' distances (``hypotheses.npz``, ``likelihood.csv``); returns the number of frames
    tracked."""
    from mhtrack.apps import track
    records: list[dict] = []

    def record(engine):
        engine.observer_wrapper = lambda obs: RecordingObserver(obs, engine.index, engine.tracker, records)

    track.run(sim, cfg, out, frames=frames, video=False, progress=progress, overwrite=True, on_engine=record,
              label=f"experiment-fusion: track, {label}")
    save_records(records, out / "hypotheses.npz")
    with open(out / "likelihood.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, LIKELIHOOD_HEADER)
        w.writeheader()
        w.writerows(record_rows(records, cfg.tracker.likelihood_lambda))
    return len(json.loads((out / "timings.json").read_text(encoding="utf-8"))["per_frame_ms"])


def read_table(path: Path) -> dict[str, np.ndarray]:
    """A CSV of numbers (and a ``state`` column, dropped) as columns."""
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return {}
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0] if k != "state"}


def _section(gt, tracks, events, area, start: int | None):
    """The summary of the frames from ``start`` on (all if None), with evaluate's metrics and
    per-target errors."""
    from mhtrack.evaluation import evaluate, within_area
    if start is not None:
        gt, tracks = gt[gt[:, 0] >= start], tracks[tracks[:, 0] >= start]
        events = [e for e in events if e["frame"] >= start]
    metrics, per_target = evaluate(within_area(gt, area), within_area(tracks, area))
    keep = ("gt_id", "frames", "matched_frames", "track_ids", "std_x_m", "std_y_m", "rmse_x_m", "rmse_y_m")
    return {"from_frame": int(gt[0, 0]) if len(gt) else None, "mota": metrics["mota"], "idf1": metrics["idf1"],
            "id_switches": metrics["id_switches"], "false_positives": metrics["false_positives"],
            "misses": metrics["misses"], "rmse_m": metrics["rmse_m"],
            "losses": sum(e["type"] == "target_lost" for e in events),
            "exits": sum(e["type"] == "target_exited" for e in events),
            "registrations": sum(e["type"] == "target_registered" for e in events),
            "targets": [{k: t[k] for k in keep} for t in metrics["targets"]]}, metrics, per_target


def evaluate_mode(sim: Path, run: Path, drop: int | None, n_frames: int) -> dict:
    """Whole-sequence and after-the-drop metrics of a run of ``n_frames`` frames (inside the
    tracking area), and its ``eval/`` folder (metrics.json, per-target plots, trajectories.png
    with the events)."""
    from mhtrack.config import load_config
    from mhtrack.evaluation import read_events, read_positions, write_report
    gt, tracks = read_positions(sim / "gt.csv"), read_positions(run / "tracks.csv")
    gt = gt[gt[:, 0] < n_frames]
    events = read_events(run / "events.jsonl")
    area = load_config(run / "config.toml").areas.tracking_area  # in force: the scenario's unless cfg sets one
    whole, metrics, per_target = _section(gt, tracks, events, area, None)
    metrics["area"] = list(area)
    write_report(metrics, per_target, run / "eval", events)
    after = _section(gt, tracks, events, area, drop)[0] if drop is not None else None
    return {"whole": whole, "after_drop": after}


def stretches(drop: int | None, n_frames: int, length: int = STRETCH_FRAMES) -> dict[str, tuple[int, int]]:
    """[start, end) of the good-light stretch (before the drop) and the bad-light one (after it)."""
    if drop is None:
        return {"good": (max(0, n_frames - length), n_frames)}
    return {"good": (max(0, drop - length), drop), "bad": (drop, min(n_frames, drop + length))}


def stretch_means(rows: dict[str, np.ndarray], spans: dict) -> dict:
    """Per stretch, the mean over targets and frames of the distances and log-likelihoods."""
    out = {}
    for name, (a, b) in spans.items():
        sel = (rows["frame"] >= a) & (rows["frame"] < b) if rows else np.zeros(0, bool)
        out[name] = {"frames": [a, b], "samples": int(sel.sum())}
        for k in ("colour_distance", "flow_distance", "log_likelihood_fused", "log_likelihood_colour",
                  "w_colour", "w_flow"):
            vals = rows[k][sel] if sel.any() else np.empty(0)
            vals = vals[np.isfinite(vals)]
            out[name][k] = float(vals.mean()) if vals.size else None
    return out


def _broken(frames: np.ndarray, *series: np.ndarray):
    """``frames`` and ``series`` with a NaN put in every gap of the frames, so that a track id that
    ends and is given anew later is not drawn as one line across the gap."""
    gap = np.flatnonzero(np.diff(frames) > 1) + 1
    return [np.insert(np.asarray(a, np.float64), gap, np.nan) for a in (frames, *series)]


def _marks(events):
    from mhtrack.evaluation import event_marks
    return [m for m in event_marks(events) if m[1] in ("light change", "background update")]


def plot_likelihood(rows: dict, spans: dict, sim: Path, camera: str, path: Path) -> None:
    """Like Fig. 5.13: per stretch a camera image, the colour (red) and flow (blue) distances, and
    the likelihood with fusion (light blue) and colour only (magenta); one line style per target."""
    import cv2
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = list(spans)
    fig, axes = plt.subplots(3, len(names), figsize=(6.5 * len(names), 9), constrained_layout=True, squeeze=False)
    styles = ["-", "--", ":", "-."]
    for c, name in enumerate(names):
        a, b = spans[name]
        img = cv2.imread(str(sim / camera / f"{(a + b) // 2:06d}.png"))
        if img is not None:
            axes[0, c].imshow(img[..., ::-1])
        axes[0, c].set(title=f"{name} light: {camera}, frame {(a + b) // 2}", xticks=[], yticks=[])
        sel = (rows["frame"] >= a) & (rows["frame"] < b) if rows else np.zeros(0, bool)
        ids = np.unique(rows["id"][sel]).astype(int) if rows else []
        for k, tid in enumerate(ids):
            s = sel & (rows["id"] == tid)
            ls = styles[k % len(styles)]
            f, col, flo, fused, only = _broken(rows["frame"][s], rows["colour_distance"][s], rows["flow_distance"][s],
                                               rows["log_likelihood_fused"][s], rows["log_likelihood_colour"][s])
            axes[1, c].plot(f, col, color="tab:red", ls=ls, label=f"colour, target {tid}")
            axes[1, c].plot(f, flo, color="tab:blue", ls=ls, label=f"flow, target {tid}")
            axes[2, c].plot(f, np.exp(fused), color="deepskyblue", ls=ls, label=f"with fusion, target {tid}")
            axes[2, c].plot(f, np.exp(only), color="magenta", ls=ls, label=f"colour only, target {tid}")
        axes[1, c].set(xlabel="frame", ylabel="mean distance of the hypotheses", ylim=(0, 1),
                       title="feature matching distance")
        axes[2, c].set(xlabel="frame", ylabel="mean likelihood of the hypotheses", yscale="log",
                       title="likelihood with and without fusion")
        for ax in axes[1:, c]:
            if len(ids):
                ax.legend(loc="best", fontsize=7)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def plot_weights(tracks: dict, events, path: Path, min_frames: int = 25, columns: int = 4) -> None:
    """Like Fig. 5.14/5.15: per target (the longest tracks) W_col and W_flow, speed, heading and
    position over time; light changes and background updates as vertical lines."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mhtrack.evaluation import mark_events
    ids, counts = np.unique(tracks["id"], return_counts=True) if tracks else (np.empty(0), np.empty(0))
    ids = [int(i) for i, n in sorted(zip(ids, counts), key=lambda p: -p[1]) if n >= min_frames][:columns]
    ids = sorted(ids) or [None]
    fig, axes = plt.subplots(4, len(ids), figsize=(5.5 * len(ids), 10), constrained_layout=True, squeeze=False)
    marks = _marks(events)
    for c, tid in enumerate(ids):
        ax = axes[:, c]
        if tid is not None:
            s = tracks["id"] == tid
            f, wc, wf, vx, vy, x, y = _broken(tracks["frame"][s], *(tracks[k][s] for k in
                                                                     ("w_colour", "w_flow", "vx", "vy", "x", "y")))
            ax[0].plot(f, wc, color="tab:red", label="W_col")
            ax[0].plot(f, wf, color="tab:blue", label="W_flow")
            ax[1].plot(f, np.hypot(vx, vy), color="k")
            ax[2].plot(f, np.degrees(np.arctan2(vy, vx)), color="k", lw=0.8)
            ax[3].plot(f, x, color="tab:red", label="x")
            ax[3].plot(f, y, color="tab:blue", label="y")
        ax[0].set(title=f"target {tid}: modality weights", ylabel="weight", ylim=(-0.05, 1.05))
        ax[1].set(ylabel="speed (m/s)")
        ax[2].set(ylabel="heading (degrees)", ylim=(-180, 180))
        ax[3].set(ylabel="position (m)", xlabel="frame")
        for k, a in enumerate(ax):
            mark_events(a, marks, set() if k == 0 else {m[1] for m in marks})  # the events named once
            if a.get_legend_handles_labels()[0]:
                a.legend(loc="best", fontsize=7)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def format_table(summary: dict) -> str:
    """The printed comparison: per section and mode MOTA, id switches, losses, per-target errors."""
    lines = []
    runs = summary["runs"]
    for section, title in (("whole", "whole sequence"), ("after_drop", f"after the light drop (frame "
                                                                         f"{summary['light_drop_frame']})")):
        if any(runs[m][section] is None for m in runs):
            continue
        lines.append(f"{title}:")
        lines.append(f"  {'':30s}" + "".join(f"{MODES[m]:>24s}" for m in runs))
        for key, fmt in (("mota", "{:.3f}"), ("idf1", "{:.3f}"), ("id_switches", "{:d}"), ("losses", "{:d}"),
                         ("exits", "{:d}"), ("registrations", "{:d}"), ("false_positives", "{:d}"), ("misses", "{:d}")):
            lines.append(f"  {key:30s}" + "".join(f"{fmt.format(runs[m][section][key]):>24s}" for m in runs))
        gt_ids = [t["gt_id"] for t in runs[next(iter(runs))][section]["targets"]]
        for k, gid in enumerate(gt_ids):
            cells = []
            for m in runs:
                t = runs[m][section]["targets"][k]
                cells.append("not matched" if t["std_x_m"] is None else
                             f"{100 * t['std_x_m']:.1f}/{100 * t['std_y_m']:.1f} ({100 * t['rmse_x_m']:.1f}/"
                             f"{100 * t['rmse_y_m']:.1f})")
            lines.append(f"  {f'target {gid} std x/y (rmse) cm':30s}" + "".join(f"{c:>24s}" for c in cells))
            matched = [f"{runs[m][section]['targets'][k]['matched_frames']}/{runs[m][section]['targets'][k]['frames']}"
                       for m in runs]
            lines.append(f"  {f'target {gid} frames matched':30s}" + "".join(f"{c:>24s}" for c in matched))
    lines.append("hypotheses' mean distances and log of their mean likelihood, averaged over targets and frames "
                 "(log-likelihood with the weights in force / with colour only):")
    for mode, stretch_means_ in summary["likelihood"].items():
        for name, s in stretch_means_.items():
            if s["samples"] == 0:
                continue
            lines.append(f"  {MODES[mode]} run, {name} light, frames {s['frames'][0]}-{s['frames'][1] - 1}: "
                         f"distance colour {s['colour_distance']:.3f}, flow {s['flow_distance']:.3f}; W "
                         f"{s['w_colour']:.2f}/{s['w_flow']:.2f}; log-likelihood {s['log_likelihood_fused']:.2f} / "
                         f"{s['log_likelihood_colour']:.2f}")
    return "\n".join(lines)


def run(out, scenario: str = DEFAULT_SCENARIO, frames: int | None = None, config=None, sim: Path | None = None,
        progress: bool = True, stretch: int = STRETCH_FRAMES) -> dict:
    """The whole experiment into the folder ``out``; returns the summary (also ``summary.json``).

    Args:
        scenario: a shipped scenario name or a scenario file (rendered into ``out/sim``).
        frames: frames to render and track (default: the scenario's, or all of ``sim``).
        config: base configuration (default: the built-in one; the areas are the scenario's).
        sim: an existing simulator output folder to track instead of rendering ``scenario``.
        stretch: frames of each lighting stretch of ``likelihood.png``.
    """
    from mhtrack.apps.demo import scenario_path
    from mhtrack.config import Config
    from mhtrack.simulator.scenario import load_scenario
    from mhtrack.simulator.writer import simulate
    from mhtrack.sources import FolderSource
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if sim is None:
        sc = load_scenario(scenario_path(scenario))
        sim = simulate(sc, out / "sim", frames, overwrite=True, progress=progress)
    else:
        sim = Path(sim)
    cfg = config or Config()
    n_frames = len(FolderSource(sim, cfg.cameras.names, cfg.cameras.calibration or None))
    n_frames = n_frames if frames is None else min(n_frames, int(frames))
    drop = light_drop_frame(sim)
    if drop is not None and drop >= n_frames:
        drop = None  # the light changes only after the frames tracked
    for mode, label in MODES.items():
        n_frames = track_mode(sim, mode_config(cfg, mode), out / mode, frames, label, progress)
    return report(out, sim, drop, n_frames, stretch, seconds=time.perf_counter() - t0)


def report(out, sim, drop: int | None, n_frames: int, stretch: int = STRETCH_FRAMES,
           seconds: float | None = None) -> dict:
    """Evaluate the runs in ``out/fusion`` and ``out/colour`` of ``n_frames`` frames of ``sim``
    (``drop``: the light-drop frame or None), draw the plots and
    write ``summary.json``; returns the summary."""
    from mhtrack.evaluation import read_events
    from mhtrack.simulator.scenario import load_scenario
    out, sim = Path(out), Path(sim)
    summary = {"scenario": load_scenario(sim / "scenario.toml").scenario.name, "sim": str(sim),
               "frames": n_frames, "light_drop_frame": drop, "runs": {}, "median_ms": {}, "likelihood": {}}
    spans = stretches(drop, n_frames, stretch)
    rows = {}
    for mode in MODES:
        summary["runs"][mode] = evaluate_mode(sim, out / mode, drop, n_frames)
        summary["median_ms"][mode] = json.loads((out / mode / "timings.json").read_text(encoding="utf-8"))["median_ms"]
        rows[mode] = read_table(out / mode / "likelihood.csv")
        summary["likelihood"][mode] = stretch_means(rows[mode], spans)
    camera = sorted(p.stem for p in (sim / "calibration").glob("*.yml"))[0]
    plot_likelihood(rows["fusion"], spans, sim, camera, out / "likelihood.png")
    events = read_events(out / "fusion" / "events.jsonl")
    plot_weights(read_table(out / "fusion" / "tracks.csv"), events, out / "weights.png")
    if seconds is not None:
        summary["seconds"] = round(seconds, 1)
    (out / "summary.json").write_text(json.dumps(summary, indent=1), encoding="utf-8")
    return summary
