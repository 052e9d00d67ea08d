"""End to end on the simulator: render a small scene, track it on the device, evaluate against
the exact ground truth."""

import json
import os

import numpy as np
import pytest

from mhtrack.config import from_dict
from mhtrack.evaluation import evaluate, read_positions

pytestmark = [pytest.mark.slow, pytest.mark.render]


EMPTY = 15  # frames of the empty room first, for the background model


def _scenario(frames=75, res=(224, 144)):
    cams = [{"name": f"cam{i}", "resolution": list(res), "position": p, "look_at": [3.0, 3.0, 0.8],
             "hfov_deg": 80.0}
            for i, p in enumerate([[0.1, 0.1, 2.9], [5.9, 0.1, 2.9], [5.9, 5.9, 2.9], [0.1, 5.9, 2.9]])]
    return {
        "scenario": {"name": "tiny", "frames": frames, "fps": 25, "seed": 3, "noise_gain": 1.0},
        "room": {"size": [6.0, 6.0, 3.0], "tracking_area": [0.5, 0.5, 5.5, 5.5]},
        "camera": cams,
        "light": [{"position": [3.0, 3.0, 2.95], "schedule": [[0, 1.0]]}],
        "target": [
            {"id": 1, "shirt": [200, 40, 40], "trousers": [40, 40, 140], "height": 1.75,
             "path": [[EMPTY, 1.8, 2.0], [frames - 1, 3.6, 2.8]]},
            {"id": 2, "shirt": [40, 160, 60], "trousers": [60, 60, 60], "height": 1.7,
             "path": [[EMPTY, 4.2, 4.0], [frames - 1, 2.6, 4.4]]},
        ],
    }


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    from mhtrack.simulator.scenario import from_dict as scenario_from_dict
    from mhtrack.simulator.writer import simulate
    from mhtrack.apps.track import run
    root = tmp_path_factory.mktemp("pipeline")
    sim = simulate(scenario_from_dict(_scenario()), root / "sim", progress=False)
    cfg = from_dict({"flow": {"enabled": False}, "lighting": {"enabled": False},
                     "background": {"learning_rate": 0.002}, "tracker": {"particle_budget": 600}})
    run(sim, cfg, root / "run", progress=False, video=True)
    return sim, root / "run"


def test_tracks_both_people_with_their_identities(tiny_run):
    sim, run_dir = tiny_run
    metrics, _ = evaluate(read_positions(sim / "gt.csv"), read_positions(run_dir / "tracks.csv"))
    assert metrics["id_switches"] == 0
    assert metrics["mota"] >= 0.9       # the first frames go to registration
    for t in metrics["targets"]:
        assert t["matched_frames"] >= 50
        assert t["std_x_m"] < 0.08 and t["std_y_m"] < 0.08, t
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
    assert sum(e["type"] == "target_registered" for e in events) == 2


def test_run_folder_contents(tiny_run):
    _, run_dir = tiny_run
    timings = json.loads((run_dir / "timings.json").read_text())
    assert {"preprocess", "integral", "tracker", "total"} <= set(timings["median_ms"])
    assert len(timings["per_frame_ms"]) == 75
    header = (run_dir / "tracks.csv").read_text().splitlines()[0]
    assert header.startswith("frame,id,x,y,z,vx,vy,vz")
    assert (run_dir / "top_view.png").stat().st_size > 1000
    assert (run_dir / "config.toml").is_file()
    import cv2
    video = cv2.VideoCapture(str(run_dir / "annotated.mkv"))
    ok, frame = video.read()
    assert ok and frame.shape == (2 * 144, 2 * 224, 3)  # the four views in a 2 x 2 grid
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 75


def test_the_floor_scan_tracks_both_people(tiny_run, tmp_path):
    """Detection by the thesis's floor scan instead of the occupancy map: both people registered,
    kept apart and tracked as closely as with the map."""
    from mhtrack.apps.track import run
    sim, _ = tiny_run
    cfg = from_dict({"flow": {"enabled": False}, "lighting": {"enabled": False},
                     "background": {"learning_rate": 0.002}, "tracker": {"particle_budget": 600},
                     "detector": {"occupancy_map": False}})
    run(sim, cfg, tmp_path / "run", progress=False)
    metrics, _ = evaluate(read_positions(sim / "gt.csv"), read_positions(tmp_path / "run" / "tracks.csv"))
    assert metrics["id_switches"] == 0 and metrics["false_positives"] == 0
    assert metrics["mota"] >= 0.85
    for t in metrics["targets"]:
        assert t["std_x_m"] < 0.08 and t["std_y_m"] < 0.08, t


def test_detect_and_evaluate_detections_commands(tiny_run, tmp_path):
    """``mhtrack detect`` finds both people in every frame set once they have stood in the views for
    a few frames, with no phantom, and ``evaluate --detections`` scores it so; the heat maps are
    written."""
    import subprocess
    import sys
    sim, _ = tiny_run
    out = tmp_path / "det"
    done = subprocess.run([sys.executable, "-m", "mhtrack", "detect", "--input", str(sim), "--out", str(out),
                           "--maps", "--quiet"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "detections in 75 frame sets" in done.stdout
    rows = np.loadtxt(out / "detections.csv", delimiter=",", skiprows=1).reshape(-1, 4)
    gt = read_positions(sim / "gt.csv")
    later = gt[gt[:, 0] >= EMPTY + 5]
    for f in np.unique(later[:, 0]):
        found, people = rows[rows[:, 0] == f, 1:3], later[later[:, 0] == f, 2:4]
        assert len(found) == len(people) == 2, f
        assert np.all(np.linalg.norm(found[:, None] - people[None], axis=2).min(axis=0) < 0.3)
    assert len(list((out / "maps").glob("*.png"))) == 75
    scored = subprocess.run([sys.executable, "-m", "mhtrack", "evaluate", "--gt", str(sim / "gt.csv"),
                             "--detections", str(out / "detections.csv"), "--out", str(out)],
                            capture_output=True, text=True)
    assert scored.returncode == 0, scored.stderr
    metrics = json.loads((out / "detection_metrics.json").read_text())
    assert metrics["moda"] > 0.85 and metrics["precision"] > 0.95 and "MODA" in scored.stdout
    again = subprocess.run([sys.executable, "-m", "mhtrack", "detect", "--input", str(sim), "--out", str(out)],
                           capture_output=True, text=True)
    assert again.returncode == 2 and "--overwrite" in again.stderr


def test_the_map_and_the_floor_scan_both_find_both_people(tiny_run):
    """``detect.detections`` runs both methods on the same pre-processed frame sets: each finds
    both people within 0.3 m once they have stood in the views for a few frames, with no phantom;
    the cell scores for the heat maps (map occupancy, mean box fill) lie in [0, 1]."""
    from mhtrack.config import load_config
    from mhtrack.apps.detect import detections
    from mhtrack.device import default_device
    from mhtrack.pipeline import areas_in_force
    from mhtrack.sources import FolderSource
    sim, _ = tiny_run
    cfg = load_config(None)
    source = FolderSource(sim, cfg.cameras.names, None)
    cfg, _, _ = areas_in_force(source, cfg)
    gt = read_positions(sim / "gt.csv")
    seen = 0
    for i, answers, ms in detections(source, cfg, default_device(), len(source), {"map": True, "scan": False}):
        assert set(ms) == {"map", "scan"} and min(ms.values()) > 0
        people = gt[gt[:, 0] == i, 2:4]
        if i < EMPTY + 5:
            continue
        for name, (found, score) in answers.items():
            assert score.ndim == 1 and np.all((score >= 0) & (score <= 1 + 1e-6)), name
            xy = np.array([p[:2] for p, _ in found]).reshape(-1, 2)
            assert len(xy) == len(people) == 2, (i, name)
            assert np.linalg.norm(xy[:, None] - people[None], axis=2).min(axis=0).max() < 0.3, (i, name)
        seen += 1
    assert seen == len(source) - EMPTY - 5


def _toml(data) -> str:
    def value(v):
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)
    lines = []
    for key, section in data.items():
        for table in section if isinstance(section, list) else [section]:
            lines.append(f"[[{key}]]" if isinstance(section, list) else f"[{key}]")
            lines += [f"{k} = {value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def test_demo_command(tmp_path):
    import subprocess
    import sys
    scenario = tmp_path / "tiny.toml"
    scenario.write_text(_toml(_scenario(frames=40, res=(160, 104))))
    run = subprocess.run([sys.executable, "-m", "mhtrack", "demo", "--scenario", str(scenario), "--out",
                          str(tmp_path / "demo"), "--frames", "40", "--quiet"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "MOTA" in run.stdout and (tmp_path / "demo" / "eval" / "metrics.json").is_file()
    bad = subprocess.run([sys.executable, "-m", "mhtrack", "demo", "--scenario", "no_such_scene", "--out",
                          str(tmp_path / "d2")], capture_output=True, text=True)
    assert bad.returncode == 2 and "no scenario 'no_such_scene'; shipped: s5_2_1_four_targets" in bad.stderr


def test_light_drop_rebuilds_the_background_and_keeps_both_people(tmp_path):
    """Scaled-down thesis 5.3.1: the lamp drops to 12 % while two people walk. The lighting
    classifier sees it in every camera, the background model is rebuilt around the targets until
    every view is covered, detection pauses meanwhile, and both keep their identities."""
    from mhtrack.simulator.scenario import from_dict as scenario_from_dict
    from mhtrack.simulator.writer import simulate
    from mhtrack.apps.track import run
    data = _scenario(frames=130)
    data["light"] = [{"position": [3.0, 3.0, 2.95], "schedule": [[0, 1.0], [44, 1.0], [45, 0.12]]}]
    # paths that turn, so that the people move across every view and expose what they hid
    data["target"][0]["path"] = [[EMPTY, 1.5, 1.6], [80, 4.4, 1.6], [129, 4.4, 3.0]]
    data["target"][1]["path"] = [[EMPTY, 4.5, 4.4], [80, 1.6, 4.4], [129, 1.6, 3.1]]
    data["room"]["ambient"] = 0.15
    sim = simulate(scenario_from_dict(data), tmp_path / "sim", progress=False)
    cfg = from_dict({"background": {"learning_rate": 0.002}, "tracker": {"particle_budget": 600}})
    run(sim, cfg, tmp_path / "run", progress=False)
    events = [json.loads(line) for line in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    changes = [e for e in events if e["type"] == "lighting_change"]
    assert sorted(e["camera"] for e in changes) == ["cam0", "cam1", "cam2", "cam3"]
    assert all(e["to"] == "insufficient" and 45 <= e["frame"] <= 65 for e in changes)
    updates = [e for e in events if e["type"] == "background_update"]
    assert updates[0]["state"] == "updating" and updates[-1]["state"] == "idle"
    assert sorted(c for e in updates[1:] for c in e["finished"]) == ["cam0", "cam1", "cam2", "cam3"]
    start, end = updates[0]["frame"], updates[-1]["frame"]
    # detection pauses while the model is rebuilt: no target is made from the changed light
    assert not any(e["type"] == "target_registered" and start <= e["frame"] <= end for e in events)
    # both people keep their identities through the dark part: flow alone carries them while
    # the colour is unusable, each hypothesis expecting the flow of its own velocity
    tracks = read_positions(tmp_path / "run" / "tracks.csv")
    gt = read_positions(sim / "gt.csv")
    metrics, _ = evaluate(gt, tracks)
    assert metrics["id_switches"] == 0 and metrics["false_positives"] == 0
    assert not any(e["type"] in ("target_lost", "target_exited") for e in events)
    dark = evaluate(gt[gt[:, 0] > end], tracks[tracks[:, 0] > end])[0]
    assert dark["misses"] == 0 and dark["motp_m"] < 0.15  # 224 x 144 images: ~3 cm a pixel


def test_live_service_serves_the_tracker(tiny_run):
    """mhtrack serve on a source folder: the tracker's engine behind the TCP server, its targets
    where the ground truth says."""
    from mhtrack.client import Client
    from mhtrack.server import open_engine
    from server_helpers import running, wait_for
    sim, _ = tiny_run
    cfg = from_dict({"flow": {"enabled": False}, "background": {"learning_rate": 0.002},
                     "tracker": {"particle_budget": 600}})
    engine = open_engine(sim, cfg)
    with running(engine, cfg) as st, Client(port=st.server.tcp_address[1]) as client:
        assert wait_for(lambda: len(client.request("get_targets")["targets"]) == 2, timeout_s=60)
        answer = client.request("get_targets", fields=["id", "position"])
        gt = read_positions(sim / "gt.csv")
        truth = gt[gt[:, 0] == answer["frame"]][:, 2:4]
        for t in answer["targets"]:
            assert np.min(np.linalg.norm(truth - np.array(t["position"][:2]), axis=1)) < 0.25
        state = client.request("get_state")
        assert state["lighting"] == {f"cam{i}": "good" for i in range(4)} and state["background_update"] == "idle"


def test_track_seed_sets_the_filters_random_numbers(tiny_run, tmp_path):
    """`mhtrack track --seed`: the same seed repeats a run exactly, another seed draws other particles."""
    import subprocess
    import sys
    sim, first = tiny_run
    runs = {}
    for name, seed in (("a", 5), ("b", 5), ("c", 6)):
        out = tmp_path / name
        done = subprocess.run([sys.executable, "-m", "mhtrack", "track", "--input", str(sim), "--out", str(out),
                               "--frames", "40", "--seed", str(seed), "--quiet"], capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        runs[name] = (out / "tracks.csv").read_text()
    assert runs["a"] == runs["b"]
    assert runs["a"] != runs["c"] and runs["c"].count("\n") > 20


# the short runs of the online parameters and the error path: colour only, a small budget
SHORT = {"flow": {"enabled": False}, "lighting": {"enabled": False}, "tracker": {"particle_budget": 600}}


@pytest.fixture(scope="module")
def short_scene(tmp_path_factory):
    """The tiny scene's two people, 150 frames: registered by frame 20, walking to the end."""
    from mhtrack.simulator.scenario import from_dict as scenario_from_dict
    from mhtrack.simulator.writer import simulate
    return simulate(scenario_from_dict(_scenario(frames=150)), tmp_path_factory.mktemp("short") / "sim",
                    progress=False)


def _until_both_tracked(engine):
    while len(engine.tracker.targets) < 2:
        assert engine.step() is not None, "the source ended before both people were tracked"


def test_an_engine_error_resets_the_tracker_and_keeps_the_source_position(short_scene):
    """A frame that fails (here a target's position made NaN, as a runaway noise parameter made it)
    costs the service its targets, not its source: it goes on with the next frame, with the
    background model it had, and finds both people again within a few frames."""
    from mhtrack.client import Client
    from mhtrack.server import open_engine
    from server_helpers import running, wait_for
    cfg = from_dict(SHORT)
    engine = open_engine(short_scene, cfg)
    processor, first = engine.processor, engine.tracker
    original = first.step

    def failing_step(frame, observer, lighting=None):
        ev = original(frame, observer, lighting)
        if frame == 30:
            next(iter(first.targets.values())).position[:] = np.nan
        return ev

    first.step = failing_step  # the first tracker's only: the reset makes another
    with running(engine, cfg) as st, Client(port=st.server.tcp_address[1]) as c:
        assert wait_for(lambda: c.request("get_state")["frame"] >= 45, timeout_s=120)
        state = c.request("get_state")
        events = c.request("get_events")["events"]
    assert state["state"] == "running" and state["reason"] is None
    resets = [e for e in events if e["type"] == "tracker_reset"]
    assert len(resets) == 1 and resets[0]["frame"] == 29 and resets[0]["reason"] == "engine error: ValueError"
    assert engine.processor is processor and engine.tracker is not first  # background kept, tracker new
    gt = read_positions(short_scene / "gt.csv")
    again = [e for e in events if e["type"] == "target_registered" and 30 < e["frame"] <= 40]
    assert len(again) == 2, events  # both found again, not after the source is played again from frame 0
    for e in again:
        truth = gt[gt[:, 0] == e["frame"]][:, 2:4]
        assert np.min(np.hypot(*(truth - e["position"]).T)) < 0.25, e


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="reads the resident size from /proc")
def test_memory_of_a_large_budget_is_returned_when_set_param_lowers_it(short_scene):
    """A budget of 200 000 (as a config file may give) takes a few hundred MB of arrays and device
    buffers; lowered online, the memory goes back to the system, not only to the pools."""
    import gc

    from mhtrack.ops._pool import return_freed_memory
    from mhtrack.server import open_engine
    engine = open_engine(short_scene, from_dict({**SHORT, "tracker": {"particle_budget": 200_000}}))
    for _ in range(12):  # the background model and the kernels' buffers of a frame without targets
        engine.step()
    gc.collect()
    return_freed_memory()  # what earlier tests freed would hide the growth
    before = _rss_bytes()
    _until_both_tracked(engine)
    engine.step()
    grown = _rss_bytes() - before
    engine.set_param("tracker.particle_budget", 2000)
    engine.step()
    engine.step()
    kept = _rss_bytes() - before
    assert grown > 80e6 and kept < grown / 4, (grown, kept)


def _range_ends(key):
    """The smallest and largest values the online parameter ``key`` takes (numbers only)."""
    import dataclasses
    import math
    import typing

    from mhtrack.config import Config
    from mhtrack.snapshot import ONLINE_RANGES
    section, name = key.split(".")
    cls = type(getattr(Config(), section))
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    tp = typing.get_type_hints(cls)[name]
    if tp not in (int, float):
        return ()
    lo, hi = ONLINE_RANGES.get(key, (f.metadata["lo"], f.metadata["hi"]))
    if f.metadata["lo_open"]:
        lo = math.nextafter(lo, math.inf) if tp is float else lo + 1
    return lo, hi


@pytest.mark.filterwarnings("error::RuntimeWarning")  # an overflow on the way counts as a failure
def test_tracking_stays_finite_at_the_ends_of_every_online_param_range(short_scene):
    """Every numeric online parameter at either end of its range: three frames each, with both
    people tracked, give finite snapshots without a numerical warning."""
    from mhtrack.server import open_engine
    from mhtrack.snapshot import ONLINE_PARAMS
    engine = open_engine(short_scene, from_dict(SHORT))
    _until_both_tracked(engine)
    defaults = engine.get_params()
    ends = [(key, value) for key in ONLINE_PARAMS for value in _range_ends(key)]
    assert len(ends) > 20
    for key, value in ends:
        engine.set_param(key, value)
        for _ in range(3):
            snapshot = engine.step()  # a snapshot holds finite positions or raises
            assert snapshot is not None, "the scene is too short for every parameter"
        engine.set_param(key, defaults[key])
        if len(engine.tracker.targets) < 2:
            engine.recover()  # both tracked again for the next parameter
            _until_both_tracked(engine)


class _Reads:
    """A config that notes each key read from its sections, "section.key" -> the values read."""

    def __init__(self, cfg, reads: dict, section: str | None = None):
        self._cfg, self._reads, self._section = cfg, reads, section

    def __getattr__(self, name):
        value = getattr(self._cfg, name)
        if self._section is None:
            return _Reads(value, self._reads, name)
        self._reads.setdefault(f"{self._section}.{name}", []).append(value)
        return value


def _read_in_a_step(engine, key):
    """The values of ``key`` the tracker reads while it steps a frame (``fusion.rule`` through the
    table in force, ``fusion.rules``)."""
    reads: dict = {}
    cfg = engine.tracker.cfg
    engine.tracker.cfg = _Reads(cfg, reads)
    try:
        engine.step()
    finally:
        engine.tracker.cfg = cfg
    section, name = key.split(".")
    return reads.get(f"{section}.{'rules' if name == 'rule' else name}", [])


def _frames_to_register(engine, most=12):
    """Frames until a person is registered again (``most`` + 1: none) once every target is lost,
    by set_param too: for one frame any evidence counts as missing and one such frame loses a target."""
    loss = {key: engine.get_params()[key] for key in ("tracker.loss_distance", "tracker.loss_frames")}
    engine.set_param("tracker.loss_distance", 1e-6)
    engine.set_param("tracker.loss_frames", 1)
    engine.step()
    assert not engine.tracker.targets
    for key, value in loss.items():
        engine.set_param(key, value)
    for n in range(1, most + 1):
        engine.step()
        if engine.tracker.targets:
            return n
    return most + 1


def _classifies_lighting(engine):
    """Whether the lighting classifier runs in the next two frames (it runs every second one)."""
    calls = []
    if engine.lighting_model is not None:
        predict = engine.lighting_model.predict
        engine.lighting_model.predict = lambda histograms: calls.append(1) or predict(histograms)
    engine.step()
    engine.step()
    return bool(calls)


def test_every_online_param_set_reaches_what_the_engine_does(short_scene):
    """Each online parameter changed with set_param on a running engine is what the next frames
    use: the thresholds read by the tracker's step, the particles the filters hold, the frames a
    detection must persist, the lighting classifier running or not. Flow is on, so that the fusion's
    rule table is used; the motion models' noises are the next test's."""
    from mhtrack.config import Config
    from mhtrack.server import open_engine
    from mhtrack.snapshot import ONLINE_PARAMS
    engine = open_engine(short_scene, from_dict({**SHORT, "flow": {"enabled": True}}))
    _until_both_tracked(engine)
    rules = [{"colour": "bad", "flow": "bad", "w_colour": 0.0, "w_flow": 0.0},
             {"colour": "bad", "flow": "good", "w_colour": 0.1, "w_flow": 0.9},
             {"colour": "good", "flow": "bad", "w_colour": 1.0, "w_flow": 0.0},
             {"colour": "good", "flow": "good", "w_colour": 0.6, "w_flow": 0.4}]
    read = {"occlusion.visibility_threshold": 0.3, "tracker.adapt_to_speed": 1.5,
            "tracker.likelihood_lambda": 0.2, "tracker.penalty": "hard", "tracker.penalty_distance": 0.5,
            "tracker.penalty_factor": 0.5, "tracker.smoothing": 0.2, "tracker.loss_distance": 0.9,
            "tracker.loss_frames": 40, "fusion.enabled": False, "fusion.speed_threshold": 0.05,
            "fusion.distance_threshold": 0.8, "fusion.heading_threshold_deg": 30.0, "fusion.rule": rules}
    model_noises = {"tracker.position_noise", "tracker.acceleration_noise"}
    seen = {"tracker.particle_budget", "detector.confirm_frames", "detector.occupancy_threshold", "detector.enabled",
            "lighting.enabled"}
    assert set(read) | model_noises | seen == set(ONLINE_PARAMS)
    defaults = engine.get_params()
    for key, value in read.items():
        engine.set_param(key, value)
        section, name = key.split(".")
        wanted = getattr(getattr(engine.cfg, section), "rules" if name == "rule" else name)
        assert wanted != getattr(getattr(Config(), section), "rules" if name == "rule" else name), key
        got = _read_in_a_step(engine, key)
        assert got and all(v == wanted for v in got), (key, got[:3])
        engine.set_param(key, defaults[key])
    engine.set_param("tracker.particle_budget", 1400)
    engine.step()
    n = len(engine.tracker.targets)
    assert n and engine.tracker.bank.segments.counts.tolist() == [1400 // n] * n
    engine.set_param("detector.confirm_frames", 8)
    assert _frames_to_register(engine) >= 8  # a person stands in view in every frame
    engine.set_param("detector.confirm_frames", defaults["detector.confirm_frames"])
    assert _frames_to_register(engine) <= 5
    # no person's silhouette is filled whole; no detection at all
    for key, value in (("detector.occupancy_threshold", 1.0), ("detector.enabled", False)):
        engine.set_param(key, value)
        assert _frames_to_register(engine, most=8) == 9, key
        engine.set_param(key, defaults[key])
        assert _frames_to_register(engine) <= 5, key
    assert not _classifies_lighting(engine)
    engine.set_param("lighting.enabled", True)
    assert _classifies_lighting(engine)
    engine.set_param("lighting.enabled", False)
    assert not _classifies_lighting(engine)
    assert set(engine.lighting.values()) == {"good"}


def test_lighting_set_param_on_without_a_readable_model_is_refused(short_scene, tmp_path):
    from mhtrack.config import ConfigError
    from mhtrack.server import open_engine
    missing = tmp_path / "nowhere.json"
    engine = open_engine(short_scene, from_dict({**SHORT, "lighting": {"enabled": False, "model": str(missing)}}))
    with pytest.raises(ConfigError) as info:
        engine.set_param("lighting.enabled", True)
    assert info.value.problems == [f"lighting.enabled: cannot switch the lighting on: {missing}: cannot read the "
                                   "lighting model (No such file or directory)"]
    assert engine.get_params()["lighting.enabled"] is False and engine.lighting_model is None


@pytest.mark.parametrize("model, key, value", [("cwna", "tracker.acceleration_noise", 2.0),
                                               ("brownian", "tracker.position_noise", 0.08)])
def test_a_motion_noise_param_set_is_the_one_predict_uses(short_scene, model, key, value):
    """The motion model is made with the tracker: set_param makes it anew with the new noise, which
    the filters' prediction then draws from (the spread of one prediction step shows it)."""
    from mhtrack.server import open_engine
    engine = open_engine(short_scene, from_dict({**SHORT, "tracker": {"particle_budget": 600, "motion_model": model,
                                                                        "adapt_to_speed": 0.0}}))
    _until_both_tracked(engine)
    used = []
    predict = engine.tracker.bank.predict
    engine.tracker.bank.predict = lambda m, *args: used.append(m) or predict(m, *args)
    engine.set_param(key, value)
    engine.step()
    assert getattr(used[-1], key.split(".")[1]) == value
    rng = np.random.default_rng(0)
    states = np.zeros((20000, 6))
    spread = used[-1].predict(states, 1.0 / engine.fps, rng)[:, 0].std()
    expected = value if model == "brownian" else 0.5 * value / engine.fps ** 2
    assert spread == pytest.approx(expected, rel=0.05)


@pytest.mark.slow
def test_people_present_at_start_leave_no_ghost_when_they_walk_away(tmp_path):
    """Two people stand in the room from the first frame and, without the empty room's first
    background, the background model learns them; when they walk away, the floor they hid shows
    as foreground. Once nobody moves there, that floor matches its surroundings: it is dropped as
    a ghost and re-learned, no track stays behind, and no person is ever taken for a ghost."""
    from mhtrack.simulator.scenario import from_dict as scenario_from_dict
    from mhtrack.simulator.writer import simulate
    from mhtrack.apps.track import run
    data = _scenario(frames=110, res=(376, 240))
    starts = {1: (2.0, 2.0), 2: (4.0, 1.5)}
    data["target"][0]["path"] = [[0, *starts[1]], [40, *starts[1]], [109, 4.2, 3.8]]
    data["target"][1]["path"] = [[0, *starts[2]], [25, *starts[2]], [109, 1.6, 4.4]]
    sim = simulate(scenario_from_dict(data), tmp_path / "sim", progress=False)
    run(sim, from_dict({"flow": {"enabled": False}, "background": {"empty_room_at_start": False}}),
        tmp_path / "run", progress=False)
    events = [json.loads(line) for line in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    ghosts = [e for e in events if e["type"] == "ghost_removed"]
    gt = read_positions(sim / "gt.csv")
    tracks = read_positions(tmp_path / "run" / "tracks.csv")
    for start, left in ((starts[1], 40), (starts[2], 25)):
        assert any(np.hypot(*np.subtract(e["position"], start)) < 0.5 for e in ghosts)
        # no track stays on the spot a second after the person left it (plus the check's half second)
        stays = tracks[(tracks[:, 0] > left + 38) & (np.hypot(*(tracks[:, 2:4] - start).T) < 0.3)]
        assert len(stays) == 0, stays
    # nobody standing where a ghost was removed: no person is taken for one
    for e in ghosts:
        here = gt[gt[:, 0] == e["frame"]]
        assert np.all(np.hypot(*(here[:, 2:4] - e["position"]).T) > 0.3), e
    late = tracks[tracks[:, 0] >= 80]
    metrics, _ = evaluate(gt[gt[:, 0] >= 80], late)
    assert metrics["misses"] <= 5 and metrics["id_switches"] == 0


@pytest.mark.slow
def test_people_standing_from_the_first_frame_are_tracked_from_the_start(tmp_path):
    """Two people stand still from the first frame to the last. The background model learns them
    unless it starts from the empty room that the other views show behind them: with it, both are
    registered within a second and tracked to the end; without it, neither is ever seen."""
    from mhtrack.simulator.scenario import from_dict as scenario_from_dict
    from mhtrack.simulator.writer import simulate
    from mhtrack.apps.track import run
    data = _scenario(frames=60, res=(376, 240))
    data["target"][0]["path"] = [[0, 2.0, 2.0], [59, 2.0, 2.0]]
    data["target"][1]["path"] = [[0, 4.0, 3.5], [59, 4.0, 3.5]]
    sim = simulate(scenario_from_dict(data), tmp_path / "sim", progress=False)
    gt = read_positions(sim / "gt.csv")
    misses = {}
    for empty_room in (True, False):
        out = tmp_path / f"run-{empty_room}"
        run(sim, from_dict({"flow": {"enabled": False}, "background": {"empty_room_at_start": empty_room}}),
            out, progress=False)
        metrics, _ = evaluate(gt, read_positions(out / "tracks.csv"))
        misses[empty_room] = metrics["misses"]
        if empty_room:
            assert metrics["false_positives"] <= 5 and metrics["id_switches"] == 0
            events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
            found = np.array([e["positions"] for e in events if e["type"] == "people_at_start"]).reshape(-1, 2)
            assert len(found) == 2
            assert np.all(np.hypot(*(found[:, None] - [[2.0, 2.0], [4.0, 3.5]]).T).min(axis=0) < 0.3)
    assert misses[True] <= 2 * 25, misses    # both found within a second
    assert misses[False] >= 2 * 55, misses   # the model learned them: nobody is found
