"""The §5.5 experiment (``mhtrack experiment-fusion``) on a tiny light drop: what it reports is
recomputed here from what it recorded, and the colour-only run is checked to be colour only."""

import json
import subprocess
import sys

import numpy as np
import pytest

from mhtrack.apps.fusion_experiment import RecordingObserver, load_records, read_table
from mhtrack.evaluation import evaluate, read_events, read_positions, within_area

pytestmark = [pytest.mark.slow, pytest.mark.render]

LAMBDA = 0.05  # the built-in tracker.likelihood_lambda, which the test's config keeps
DROP = 40      # first frame of the dark light

SCENARIO = f"""
[scenario]
name = "tiny_fusion"
frames = 76
fps = 25
seed = 5
noise_gain = 1.0

[room]
tracking_area = [0.5, 0.5, 5.5, 5.5]
ambient = 0.15
""" + "".join(f"""
[[camera]]
name = "cam{i}"
resolution = [192, 120]
position = [{x}, {y}, 2.9]
look_at = [3.0, 3.0, 0.8]
""" for i, (x, y) in enumerate([(0.1, 0.1), (5.9, 0.1), (5.9, 5.9), (0.1, 5.9)])) + f"""
[[light]]
position = [3.0, 3.0, 2.95]
schedule = [[0, 1.0], [{DROP - 1}, 1.0], [{DROP}, 0.12]]

[[target]]
id = 1
shirt = [200, 40, 40]
trousers = [40, 40, 140]
height = 1.75
path = [[10, 1.5, 1.6], [55, 4.4, 1.6], [75, 4.4, 3.0]]

[[target]]
id = 2
shirt = [40, 160, 60]
trousers = [60, 60, 60]
height = 1.7
path = [[10, 4.5, 4.4], [55, 1.6, 4.4], [75, 1.6, 3.1]]
"""


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    root = tmp_path_factory.mktemp("fusion_experiment")
    (root / "tiny.toml").write_text(SCENARIO)
    (root / "cfg.toml").write_text("[background]\nlearning_rate = 0.002\n[tracker]\nparticle_budget = 400\n")
    run = subprocess.run([sys.executable, "-m", "mhtrack", "experiment-fusion", "--out", str(root / "out"),
                          "--scenario", str(root / "tiny.toml"), "--config", str(root / "cfg.toml"),
                          "--stretch", "20"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    return root / "out", run


def _log_mean_likelihood(colour, flow, views, w):
    """Independent: log of the mean over hypotheses of exp(-sum_views d^2 / lambda)."""
    d = w[0] * colour.astype(np.float64) + w[1] * flow.astype(np.float64)
    e = -np.sum(np.where(views[None], d, 0.0) ** 2, axis=1) / LAMBDA
    return np.log(np.mean(np.exp(e - e.max()))) + e.max()


def test_outputs_and_progress(experiment):
    out, run = experiment
    for name in ("summary.json", "likelihood.png", "weights.png"):
        assert (out / name).stat().st_size > 1000, name
    for mode in ("fusion", "colour"):
        for name in ("tracks.csv", "events.jsonl", "hypotheses.npz", "likelihood.csv", "eval/metrics.json",
                     "eval/trajectories.png"):
            assert (out / mode / name).is_file(), (mode, name)
    assert "experiment-fusion: track, fusion on: frame 76/76" in run.stderr   # progress of the long parts
    assert "simulate tiny_fusion: 76 frames" in run.stderr
    assert "whole sequence:" in run.stdout and f"after the light drop (frame {DROP}):" in run.stdout


def test_reported_likelihoods_are_those_of_the_recorded_distances(experiment):
    out, _ = experiment
    for mode in ("fusion", "colour"):
        records = load_records(out / mode / "hypotheses.npz")
        rows = read_table(out / mode / "likelihood.csv")
        assert len(records) == len(rows["frame"]) > 50
        for k, r in enumerate(records):
            assert (rows["frame"][k], rows["id"][k]) == (r["frame"], r["id"])
            v = r["views"]
            if not v.any():
                assert np.isnan(rows["log_likelihood_fused"][k])
                continue
            assert rows["log_likelihood_fused"][k] == pytest.approx(
                _log_mean_likelihood(r["colour"], r["flow"], v, r["weights"]), rel=1e-6, abs=1e-6)
            assert rows["log_likelihood_colour"][k] == pytest.approx(
                _log_mean_likelihood(r["colour"], r["flow"], v, (1.0, 0.0)), rel=1e-6, abs=1e-6)
            rms = np.sqrt(np.mean(r["colour"][:, v].astype(np.float64) ** 2, axis=1))
            assert rows["colour_distance"][k] == pytest.approx(rms.mean(), rel=1e-6)
        # the weights the observer saw in use are those the tracker published for that frame
        tracks = read_table(out / mode / "tracks.csv")
        published = {(int(f), int(i)): (wc, wf) for f, i, wc, wf in
                     zip(tracks["frame"], tracks["id"], tracks["w_colour"], tracks["w_flow"])}
        for r in records:
            assert published[(r["frame"], r["id"])] == pytest.approx(r["weights"], abs=1e-4)
    summary = json.loads((out / "summary.json").read_text())
    rows = read_table(out / "fusion" / "likelihood.csv")
    good = summary["likelihood"]["fusion"]["good"]
    assert good["frames"] == [DROP - 20, DROP]
    sel = (rows["frame"] >= DROP - 20) & (rows["frame"] < DROP) & np.isfinite(rows["log_likelihood_fused"])
    assert good["log_likelihood_fused"] == pytest.approx(rows["log_likelihood_fused"][sel].mean())


def test_colour_only_run_is_colour_only_and_fusion_follows_the_light(experiment):
    out, _ = experiment
    colour = load_records(out / "colour" / "hypotheses.npz")
    assert all(r["weights"] == (1.0, 0.0) for r in colour)
    tracks = read_table(out / "colour" / "tracks.csv")
    assert np.all(tracks["w_colour"] == 1.0) and np.all(tracks["w_flow"] == 0.0)
    # the flow is still measured: once two frames are in, regions on a walking person find flow
    flow = np.concatenate([r["flow"][:, r["views"]].ravel() for r in colour if r["frame"] >= 15])
    assert flow.size and (flow < 0.9).mean() > 0.5
    fusion = load_records(out / "fusion" / "hypotheses.npz")
    events = read_events(out / "fusion" / "events.jsonl")
    change = min(e["frame"] for e in events if e["type"] == "lighting_change")
    assert DROP <= change <= DROP + 20
    before = {r["weights"] for r in fusion if r["frame"] < change}
    after = {r["weights"] for r in fusion if r["frame"] > change}
    assert (0.8, 0.2) in before and before <= {(0.8, 0.2), (1.0, 0.0)}   # good light: colour and flow
    assert after and all(w[0] == 0.0 for w in after)                     # insufficient light: no colour


def test_summary_is_the_evaluation_of_the_runs(experiment):
    out, _ = experiment
    summary = json.loads((out / "summary.json").read_text())
    assert summary["light_drop_frame"] == DROP and summary["frames"] == 76
    area = (0.5, 0.5, 5.5, 5.5)
    gt = within_area(read_positions(out / "sim" / "gt.csv"), area)
    for mode in ("fusion", "colour"):
        tracks = within_area(read_positions(out / mode / "tracks.csv"), area)
        events = read_events(out / mode / "events.jsonl")
        for section, start in (("whole", 0), ("after_drop", DROP)):
            metrics, _ = evaluate(gt[gt[:, 0] >= start], tracks[tracks[:, 0] >= start])
            got = summary["runs"][mode][section]
            assert got["mota"] == pytest.approx(metrics["mota"]) and got["id_switches"] == metrics["id_switches"]
            assert got["losses"] == sum(e["type"] == "target_lost" and e["frame"] >= start for e in events)
            assert got["exits"] == sum(e["type"] == "target_exited" and e["frame"] >= start for e in events)
            for t, m in zip(got["targets"], metrics["targets"]):
                assert t["std_x_m"] == m["std_x_m"] and t["rmse_y_m"] == m["rmse_y_m"]


class _Target:
    def __init__(self, tid, weights):
        self.id, self.weights = tid, weights


class _Tracker:
    targets = {3: _Target(3, (0.8, 0.2)), 5: _Target(5, (0.0, 1.0))}


class _Observer:
    def distances(self, particles, owner, velocities, references, views):
        return particles[:, :2] * 0.1, particles[:, 1:] * 0.2

    def occupancy(self, positions):
        return "passed through"


def test_recording_observer_splits_by_target(rng):
    sink = []
    obs = RecordingObserver(_Observer(), 17, _Tracker(), sink)
    particles = rng.random((7, 3))
    owner = np.array([0, 0, 0, 1, 1, 1, 1])
    views = np.array([[True, False], [True, True]])
    colour, flow = obs.distances(particles, owner, np.zeros((2, 3)), np.zeros((2, 2, 5)), views)
    np.testing.assert_array_equal(colour, particles[:, :2] * 0.1)
    assert [(r["frame"], r["id"], r["weights"]) for r in sink] == [(17, 3, (0.8, 0.2)), (17, 5, (0.0, 1.0))]
    np.testing.assert_allclose(sink[1]["flow"], particles[3:, 1:] * 0.2, rtol=1e-6)
    np.testing.assert_array_equal(sink[0]["views"], [True, False])
    np.testing.assert_allclose(sink[1]["particles"], particles[3:], rtol=1e-6)
    assert obs.occupancy(None) == "passed through"
    with pytest.raises(RuntimeError, match="measured 1 targets but holds 2"):
        obs.distances(particles[:3], owner[:3], np.zeros((1, 3)), np.zeros((1, 2, 5)), views[:1])


def test_experiment_errors_are_one_line(tmp_path):
    bad = subprocess.run([sys.executable, "-m", "mhtrack", "experiment-fusion", "--out", str(tmp_path / "o"),
                          "--scenario", "no_such_scene"], capture_output=True, text=True)
    assert bad.returncode == 2 and "no scenario 'no_such_scene'" in bad.stderr and "Traceback" not in bad.stderr
    bad = subprocess.run([sys.executable, "-m", "mhtrack", "experiment-fusion", "--out", str(tmp_path / "o"),
                          "--input", str(tmp_path)], capture_output=True, text=True)
    assert bad.returncode == 2 and "not a simulator output folder" in bad.stderr
