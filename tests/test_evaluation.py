import json
import subprocess
import sys

import numpy as np
import pytest

from mhtrack.evaluation import (EvaluationError, accumulate, detection_metrics, evaluate, floor_distances,
                                read_detections, read_positions, summarise, write_report)

# py-motmetrics 1.4.0's test vectors (see ../shared/data/motmetrics_tud/SOURCE.md)
EXPECTED = {
    "TUD-Campus": dict(idf1=0.557659, mota=0.526462, motp=0.277201, id_switches=7, false_positives=13,
                       misses=150, mostly_tracked=1, gt_targets=8),
    "TUD-Stadtmitte": dict(idf1=0.644619, mota=0.564014, motp=0.345904, id_switches=7, false_positives=45,
                           misses=452, mostly_tracked=5, gt_targets=10),
    "OVERALL": dict(idf1=0.624296, mota=0.555116, motp=0.330177, id_switches=14, false_positives=58,
                    misses=602, gt_targets=18),
}


def _iou_distances(a, b, max_d=0.5):
    """1 - IoU of boxes (left, top, width, height); NaN above ``max_d``: the test vectors' rule."""
    a, b = np.asarray(a, float).reshape(-1, 4), np.asarray(b, float).reshape(-1, 4)
    iw = np.clip(np.minimum(a[:, None, 0] + a[:, None, 2], b[None, :, 0] + b[None, :, 2])
                 - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(a[:, None, 1] + a[:, None, 3], b[None, :, 1] + b[None, :, 3])
                 - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = iw * ih
    d = 1 - inter / (a[:, None, 2] * a[:, None, 3] + b[None, :, 2] * b[None, :, 3] - inter)
    d[d > max_d] = np.nan
    return d


def test_wrapper_reproduces_motmetrics_test_vectors(shared_data):
    root = shared_data / "motmetrics_tud"
    if not root.is_dir():
        pytest.skip(f"{root} not found")
    accs = []
    for seq in ("TUD-Campus", "TUD-Stadtmitte"):
        gt = np.loadtxt(root / seq / "gt.txt", delimiter=",")
        gt = gt[gt[:, 6] >= 1]
        ts = np.loadtxt(root / seq / "test.txt", delimiter=",")
        frames = np.union1d(gt[:, 0], ts[:, 0])
        accs.append(accumulate((f, gt[gt[:, 0] == f, 1], ts[ts[:, 0] == f, 1],
                                _iou_distances(gt[gt[:, 0] == f, 2:6], ts[ts[:, 0] == f, 2:6]))
                               for f in frames))
    got = summarise(accs, ["TUD-Campus", "TUD-Stadtmitte"])
    for seq, expected in EXPECTED.items():
        for key, value in expected.items():
            assert got[seq][key] == pytest.approx(value, abs=1e-3), (seq, key)


def _write(path, rows):
    with open(path, "w") as fh:
        fh.write("frame,id,x,y,z,vx,vy,vz\n")
        for r in rows:
            fh.write(",".join(f"{v:g}" for v in r) + ",0,0,0\n")


def _scene(rng, frames=200):
    t = np.arange(frames)
    gt = []
    for gid, (x0, y0, vx, vy) in {1: (1, 1, 0.01, 0.0), 2: (4, 1, 0, 0.012), 3: (2, 4, 0.008, -0.006)}.items():
        for f in t:
            gt.append([f, gid, x0 + vx * f, y0 + vy * f, 0.0])
    return np.array(gt)


@pytest.mark.slow
def test_floor_metrics_against_independent_count(rng, tmp_path):
    gt = _scene(rng)
    noise = rng.normal(0, 0.03, (len(gt), 2))
    tracks = gt.copy()
    tracks[:, 2:4] += noise
    tracks[:, 1] += 10                                   # track ids differ from gt ids
    # target 3 is missed in frames 50-59, and its track comes back with a new id from frame 60
    keep = ~((gt[:, 1] == 3) & (gt[:, 0] >= 50) & (gt[:, 0] < 60))
    tracks[(gt[:, 1] == 3) & (gt[:, 0] >= 60), 1] = 99
    tracks = tracks[keep]
    # a false positive far from everyone in frames 100-104
    fp = np.array([[f, 50, 5.5, 5.5, 0] for f in range(100, 105)])
    tracks = np.vstack([tracks, fp])
    _write(tmp_path / "gt.csv", gt)
    _write(tmp_path / "tracks.csv", tracks)
    metrics, per_target = evaluate(read_positions(tmp_path / "gt.csv"), read_positions(tmp_path / "tracks.csv"))
    assert metrics["misses"] == 10
    assert metrics["false_positives"] == 5
    assert metrics["id_switches"] == 1
    assert metrics["mota"] == pytest.approx(1 - (10 + 5 + 1) / len(gt))
    matched = np.linalg.norm(noise[keep], axis=1)
    assert metrics["motp_m"] == pytest.approx(matched.mean(), rel=1e-4)
    assert metrics["rmse_m"] == pytest.approx(np.sqrt(np.mean(matched ** 2)), rel=1e-4)
    t1 = next(t for t in metrics["targets"] if t["gt_id"] == 1)
    e1 = noise[gt[:, 1] == 1]
    assert t1["std_x_m"] == pytest.approx(np.std(e1[:, 0]), rel=1e-3)
    assert t1["rmse_y_m"] == pytest.approx(np.sqrt(np.mean(e1[:, 1] ** 2)), rel=1e-3)
    t3 = next(t for t in metrics["targets"] if t["gt_id"] == 3)
    assert t3["matched_frames"] == 190 and t3["track_ids"] == [13, 99]
    out = write_report(metrics, per_target, tmp_path / "eval")
    assert json.loads(out.read_text())["id_switches"] == 1
    assert all((tmp_path / "eval" / f"target_{g}.png").stat().st_size > 1000 for g in (1, 2, 3))


def test_errors_along_and_across_the_way_against_the_paths_own_directions(rng):
    """A person walks a circle counter-clockwise at 0.8 m/s, stands for 30 frames, then walks a
    straight line; the track trails them by 6 cm and sits 3 cm to their left, with noise. Against
    the split on the path's true directions (the circle's tangent, the line's heading); the frames
    standing still, and the first and last frame, have no direction and are left out."""
    fps, r, speed = 25.0, 1.5, 0.8
    n_circle = 150
    a = np.arange(n_circle) * speed / fps / r
    circle = np.column_stack([3 + r * np.cos(a), 3 + r * np.sin(a)])
    tangent = np.column_stack([-np.sin(a), np.cos(a)])
    stop = np.repeat(circle[-1:], 30, axis=0)
    line = circle[-1] + np.outer(np.arange(1, 80) * speed / fps, [0.6, -0.8])
    xy = np.vstack([circle, stop, line])
    # the last frame standing has the first step ahead: it moves on, at half the speed
    heading = np.vstack([tangent, np.full((29, 2), np.nan), np.tile([0.6, -0.8], (80, 1))])
    frames = np.arange(len(xy))
    left = np.column_stack([-heading[:, 1], heading[:, 0]])
    noise = rng.normal(0, 0.02, (len(xy), 2))
    track = xy - 0.06 * np.nan_to_num(heading) + 0.03 * np.nan_to_num(left) + noise
    gt = np.column_stack([frames, np.ones(len(xy)), xy, np.zeros(len(xy))])
    tracks = np.column_stack([frames, np.full(len(xy), 7), track, np.zeros(len(xy))])
    t = evaluate(gt, tracks)[0]["targets"][0]
    # the central difference along the circle is a chord, within half a step's turn of the tangent
    moving = np.isfinite(heading[:, 0])
    moving[[0, len(xy) - 1]] = False  # one neighbour only
    assert t["moving_frames"] == moving.sum()
    e = (track - xy)[moving]
    along = np.sum(e * heading[moving], axis=1)
    across = np.sum(e * left[moving], axis=1)
    assert t["along_mean_m"] == pytest.approx(along.mean(), abs=2e-4)
    assert t["along_std_m"] == pytest.approx(along.std(), abs=2e-4)
    assert t["across_mean_m"] == pytest.approx(across.mean(), abs=2e-4)
    assert t["across_std_m"] == pytest.approx(across.std(), abs=2e-4)
    assert t["along_mean_m"] == pytest.approx(-0.06, abs=0.004) and t["across_mean_m"] == pytest.approx(0.03, abs=0.004)
    standing = evaluate(gt[n_circle:n_circle + 30], tracks[n_circle:n_circle + 30])[0]["targets"][0]
    assert standing["moving_frames"] == 0 and standing["along_mean_m"] is None


def test_gate_excludes_far_tracks():
    d = floor_distances(np.array([[0, 0], [1, 1]]), np.array([[0.3, 0.4], [3, 3]]), 0.5)
    assert d[0, 0] == pytest.approx(0.5) and np.isnan(d[0, 1]) and np.isnan(d[1]).all()


def test_bad_files(tmp_path):
    (tmp_path / "a.csv").write_text("frame,id,x\n1,2,3\n")
    with pytest.raises(EvaluationError, match="header lacks y, z"):
        read_positions(tmp_path / "a.csv")
    (tmp_path / "b.csv").write_text("frame,id,x,y,z\n1,2,3,four,5\n")
    with pytest.raises(EvaluationError, match=r"b.csv:2: malformed row"):
        read_positions(tmp_path / "b.csv")
    with pytest.raises(EvaluationError, match="cannot read"):
        read_positions(tmp_path / "none.csv")


@pytest.mark.slow
def test_cli_evaluate(tmp_path, rng):
    gt = _scene(rng, 30)
    _write(tmp_path / "gt.csv", gt)
    _write(tmp_path / "tracks.csv", gt + [0, 0, 0.02, -0.01, 0])
    run = subprocess.run([sys.executable, "-m", "mhtrack", "evaluate", "--gt", str(tmp_path / "gt.csv"),
                          "--tracks", str(tmp_path / "tracks.csv"), "--out", str(tmp_path / "ev")],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    m = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert m["mota"] == 1.0 and m["motp_m"] == pytest.approx(np.hypot(0.02, 0.01), rel=1e-6)
    assert "MOTA 1.000" in run.stdout
    bad = subprocess.run([sys.executable, "-m", "mhtrack", "evaluate", "--gt", str(tmp_path / "x.csv"),
                          "--tracks", str(tmp_path / "tracks.csv"), "--out", str(tmp_path / "ev")],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "cannot read" in bad.stderr and "Traceback" not in bad.stderr


def test_area_restricts_both_sides():
    from mhtrack.evaluation import within_area
    rows = np.array([[0, 1, 0.3, 1.0, 0], [0, 2, 1.0, 1.0, 0], [1, 1, 5.6, 5.4, 0], [1, 2, 5.5, 5.5, 0]])
    np.testing.assert_array_equal(within_area(rows, (0.5, 0.5, 5.5, 5.5))[:, :2], [[0, 2], [1, 2]])


@pytest.mark.slow
def test_trajectories_figure_draws_what_metrics_report(rng, tmp_path):
    """The summary figure (thesis Fig. 5.8): one row per target; its series are the truth, the
    matched track and their difference, and the printed standard deviations are metrics.json's."""
    from mhtrack.evaluation import error_series, event_marks, read_events
    gt = _scene(rng, 120)
    noise = rng.normal(0, 0.04, (len(gt), 2))
    tracks = gt.copy()
    tracks[:, 2:4] += noise
    gone = (gt[:, 1] == 2) & (gt[:, 0] >= 80)  # target 2's track is lost at frame 80
    tracks = tracks[~gone]
    _write(tmp_path / "gt.csv", gt)
    _write(tmp_path / "tracks.csv", tracks)
    events = [{"type": "lighting_change", "frame": 40, "camera": c} for c in ("cam0", "cam1")]
    events += [{"type": "background_update", "frame": 41, "state": "updating"},
               {"type": "target_lost", "frame": 80, "id": 2}, {"type": "target_registered", "frame": 3, "id": 1},
               {"type": "target_exited", "frame": 90, "id": 2}, {"type": "target_exited", "frame": 90, "id": 3}]
    (tmp_path / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    assert read_events(tmp_path / "events.jsonl") == events
    assert [m[:2] for m in event_marks(events)] == [(3, "target registered"), (40, "light change"),
                                                     (41, "background update"), (80, "target lost"),
                                                     (90, "target exited")]
    metrics, per_target = evaluate(read_positions(tmp_path / "gt.csv"), read_positions(tmp_path / "tracks.csv"))
    for te, summary in zip(per_target, metrics["targets"]):
        s = error_series(te)
        mine = gt[:, 1] == te.gt_id
        np.testing.assert_array_equal(s["frames"], gt[mine, 0])
        np.testing.assert_allclose(s["truth"], gt[mine, 2:4], atol=1e-6)
        expected = np.where((gone[mine])[:, None], np.nan, noise[mine])
        np.testing.assert_allclose(s["error"], expected, atol=1.1e-5)  # the CSV keeps 6 digits
        ok = ~gone[mine]
        assert s["std_m"] == pytest.approx((np.std(noise[mine][ok, 0]), np.std(noise[mine][ok, 1])), rel=1e-3)
        assert s["std_m"] == (summary["std_x_m"], summary["std_y_m"])
    run = subprocess.run([sys.executable, "-m", "mhtrack", "evaluate", "--gt", str(tmp_path / "gt.csv"),
                          "--tracks", str(tmp_path / "tracks.csv"), "--out", str(tmp_path / "ev"),
                          "--events", str(tmp_path / "events.jsonl")], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    import cv2
    figure = cv2.imread(str(tmp_path / "ev" / "trajectories.png"))
    assert figure.shape[0] == 3 * 270 and figure.shape[1] == 13 * 90  # three rows of 3 x 13 inches at 90 dpi
    assert figure.std() > 10  # something is drawn
    (tmp_path / "bad.jsonl").write_text('{"type": "x", "frame": 1}\n{"frame": 2}\n')
    bad = subprocess.run([sys.executable, "-m", "mhtrack", "evaluate", "--gt", str(tmp_path / "gt.csv"),
                          "--tracks", str(tmp_path / "tracks.csv"), "--out", str(tmp_path / "ev"),
                          "--events", str(tmp_path / "bad.jsonl")], capture_output=True, text=True)
    assert bad.returncode == 2 and "bad.jsonl:2: not an event" in bad.stderr and "Traceback" not in bad.stderr


def _target(gt_id, track_ids):
    from mhtrack.evaluation import TargetErrors
    n = len(track_ids)
    xy = np.zeros((n, 2))
    return TargetErrors(gt_id, np.arange(n), xy, np.where(np.array(track_ids)[:, None] >= 0, xy, np.nan),
                        np.array(track_ids))


def test_a_tracks_events_go_on_its_targets_row_only_the_runs_on_every_row():
    """trajectories.png: registered / lost / exited (with a track ``id``) on the row of the target
    that track was matched to; light changes, background updates, camera problems on all rows."""
    from mhtrack.evaluation import target_event_marks
    one = _target(1, [5, 5, -1, 7, 7])   # target 1: track 5, then (after a miss) track 7
    two = _target(2, [6, 6, 6, 6, 6])
    events = [{"type": "target_registered", "frame": 0, "id": 5}, {"type": "target_registered", "frame": 0, "id": 6},
              {"type": "target_lost", "frame": 2, "id": 5}, {"type": "target_registered", "frame": 3, "id": 7},
              {"type": "target_exited", "frame": 4, "id": 6}, {"type": "target_lost", "frame": 4, "id": 99},
              {"type": "lighting_change", "frame": 1, "camera": "cam0"},
              {"type": "lighting_change", "frame": 1, "camera": "cam1"},
              {"type": "background_update", "frame": 2, "state": "updating"},
              {"type": "camera_problem", "frame": 3, "message": "camera cam1: no frame"},
              {"type": "state", "frame": 4, "state": "standby"}]
    rows = target_event_marks(events, [one, two])
    assert [m[:2] for m in rows[0]] == [(0, "target registered"), (1, "light change"), (2, "background update"),
                                        (2, "target lost"), (3, "camera problem"), (3, "target registered")]
    assert [m[:2] for m in rows[1]] == [(0, "target registered"), (1, "light change"), (2, "background update"),
                                        (3, "camera problem"), (4, "target exited")]
    assert target_event_marks([], [one, two]) == [[], []]


def test_plot_trajectories_draws_each_row_with_its_own_marks(monkeypatch, tmp_path):
    from mhtrack import evaluation
    drawn = []
    monkeypatch.setattr(evaluation, "_draw_target", lambda axes, te, marks=(): drawn.append((te.gt_id, marks)))
    events = [{"type": "target_lost", "frame": 3, "id": 6}, {"type": "lighting_change", "frame": 1}]
    evaluation.plot_trajectories([_target(1, [5] * 5), _target(2, [6] * 5)], tmp_path / "t.png", events)
    assert [(gid, [m[:2] for m in marks]) for gid, marks in drawn] == [
        (1, [(1, "light change")]), (2, [(1, "light change"), (3, "target lost")])]
    assert (tmp_path / "t.png").stat().st_size > 1000


def test_a_run_of_consecutive_marks_is_one_line_and_a_span():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mhtrack.evaluation import event_marks, mark_events
    events = [{"type": "camera_problem", "frame": f, "message": "m"} for f in (10, 11, 12, 13, 30)]
    events += [{"type": "lighting_change", "frame": 12}]
    fig, ax = plt.subplots()
    labelled = set()
    mark_events(ax, event_marks(events), labelled)
    assert sorted(line.get_xdata()[0] for line in ax.lines) == [10, 12, 30]
    spans = [p.get_patch_transform().transform(p.get_path().vertices)[:, 0] for p in ax.patches]  # x in frames
    assert len(spans) == 1 and (spans[0].min(), spans[0].max()) == (10, 13)
    assert [line.get_label() for line in ax.lines if not line.get_label().startswith("_")] == \
        ["camera problem", "light change"] and labelled == {"camera problem", "light change"}
    plt.close(fig)


def _best_assignment(people, found, gate):
    """The distances of the pairs within ``gate`` of the one-to-one pairing with the most of
    them, then the least summed distance, by trying every pairing of the smaller set into the
    larger."""
    import itertools
    small, large = (people, found) if len(people) <= len(found) else (found, people)
    best_key, best = (0, 0.0), []
    for chosen in itertools.permutations(range(len(large)), len(small)):
        kept = [d for d in (np.hypot(*(small[i] - large[j])) for i, j in enumerate(chosen)) if d <= gate]
        if (len(kept), -sum(kept)) > best_key:
            best_key, best = (len(kept), -sum(kept)), kept
    return best


def test_detection_metrics_against_every_pairing(rng):
    """Frames of up to 4 people and 5 detections, some near, some beyond the gate: the counts and
    MODP are those of the best one-to-one pairing found by trying them all."""
    gt_rows, det_rows = [], []
    matches = fp = misses = 0
    closeness = 0.0
    for f in range(40):
        people = rng.uniform(0, 3, (rng.integers(0, 5), 2))
        near = people[rng.random(len(people)) < 0.7]
        near = near + rng.normal(0, 0.25, near.shape)
        found = np.vstack([near, rng.uniform(0, 3, (rng.integers(0, 3), 2))])
        gt_rows += [[f, i, x, y, 0] for i, (x, y) in enumerate(people)]
        det_rows += [[f, x, y, 1.0] for x, y in found]
        kept = _best_assignment(people, found, 0.5)
        matches += len(kept)
        closeness += sum(1 - d / 0.5 for d in kept)
        fp += len(found) - len(kept)
        misses += len(people) - len(kept)
    gt, det = np.array(gt_rows), np.array(det_rows).reshape(-1, 4)
    m = detection_metrics(gt, det)
    assert (m["matches"], m["false_positives"], m["misses"]) == (matches, fp, misses)
    assert matches > 20 and fp > 5 and misses > 5
    assert m["moda"] == pytest.approx(1 - (fp + misses) / (matches + misses))
    assert m["modp"] == pytest.approx(closeness / matches)
    assert m["precision"] == pytest.approx(matches / (matches + fp))
    exact = detection_metrics(gt, np.column_stack([gt[:, 0], gt[:, 2:4], np.ones(len(gt))]))
    assert exact["moda"] == 1.0 and exact["modp"] == 1.0


def test_read_detections_and_bad_files(tmp_path):
    good = tmp_path / "d.csv"
    good.write_text("frame,x,y,score\n2,1.0,2.0,0.9\n0,0.5,0.5,0.7\n")
    np.testing.assert_array_equal(read_detections(good), [[0, 0.5, 0.5, 0.7], [2, 1.0, 2.0, 0.9]])
    good.write_text("y,frame,x\n2.0,3,1.0\n")  # any column order; no score: each scores 1
    np.testing.assert_array_equal(read_detections(good), [[3, 1.0, 2.0, 1.0]])
    for text, message in (("frame,x\n0,1\n", "header lacks y"), ("frame,x,y\n0,1,zz\n", "malformed"),
                          ("frame,x,y\n0,1,nan\n", "non-finite")):
        good.write_text(text)
        with pytest.raises(EvaluationError, match=message):
            read_detections(good)


def test_evaluate_scores_one_segment_of_a_recording(tmp_path, capsys, monkeypatch):
    """A recording that spans a stop and a start holds two passes of the source, both from frame 0:
    evaluate scores the one asked for, and refuses to merge them."""
    from mhtrack import evaluation
    from mhtrack.apps import cli
    for plot in ("plot_target", "plot_trajectories"):  # the plots have tests of their own; here they cost seconds
        monkeypatch.setattr(evaluation, plot, lambda *args, **kwargs: None)
    from mhtrack.recorder import Recorder
    from mhtrack.snapshot import Snapshot, TargetState
    frames = 12
    truth = {(f, i): (1.0 + 0.05 * f, 1.0 + i, 0.9) for f in range(frames) for i in (1, 2)}
    _write(tmp_path / "gt.csv", [(f, i, *p) for (f, i), p in sorted(truth.items())])
    offsets = (0.10, 0.0)  # the first pass 10 cm off in x, the second exact
    with Recorder(tmp_path / "run") as rec:
        for dx in offsets:
            for f in range(frames):
                targets = tuple(TargetState(i, (truth[f, i][0] + dx, *truth[f, i][1:])) for i in (1, 2))
                events = ({"type": "target_registered", "frame": f, "id": 1},) if f == 3 else ()
                rec.write(Snapshot(f, f / 25, targets, events=events))
    argv = ["evaluate", "--gt", str(tmp_path / "gt.csv"), "--tracks", str(tmp_path / "run" / "tracks.csv"),
            "--events", str(tmp_path / "run" / "events.jsonl")]
    assert cli.main([*argv, "--out", str(tmp_path / "both")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds 2 segments (0, 1" in err and "--segment" in err
    for segment, dx in enumerate(offsets):
        assert cli.main([*argv, "--segment", str(segment), "--out", str(tmp_path / f"s{segment}")]) == 0
        m = json.loads((tmp_path / f"s{segment}" / "metrics.json").read_text())
        assert m["segment"] == segment and m["matches"] == len(truth) and m["false_positives"] == 0
        assert m["motp_m"] == pytest.approx(dx, abs=1e-6) and m["id_switches"] == 0
    from mhtrack.evaluation import read_events
    assert [e["frame"] for e in read_events(tmp_path / "run" / "events.jsonl", 1)] == [0, 3]  # marker, its own
    assert cli.main([*argv, "--segment", "2", "--out", str(tmp_path / "s2")]) == 2
    assert "no rows of segment 2 (it has rows of 0, 1)" in capsys.readouterr().err
