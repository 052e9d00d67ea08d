"""The recorder writes every frame as it happens; the replay reads the same data back."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO
from mhtrack.recorder import TRACKS_HEADER, Recorder
from mhtrack.replay import ReplayEngine
from mhtrack.snapshot import Snapshot, SourceError, TargetState
from server_helpers import FakeEngine, fake_position, record_fake


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.reader(f))


def test_every_frame_is_on_disk_before_the_next(tmp_path):
    engine = FakeEngine(n_targets=3, fps=20.0)
    with Recorder(tmp_path / "run") as rec:
        for n in range(1, 8):
            snap = engine.step()
            rec.write(snap)
            rows = _rows(tmp_path / "run" / "tracks.csv")  # read while the recorder is still open
            assert tuple(rows[0]) == TRACKS_HEADER
            assert len(rows) == 1 + 3 * n
            for row in rows[-3:]:
                frame, tid = int(row[0]), int(row[1])
                assert frame == n - 1
                assert [float(v) for v in row[2:5]] == pytest.approx(fake_position(tid, frame, 20.0), abs=1e-6)
                assert (float(row[8]), float(row[9]), row[10]) == (0.8, 0.2, "tracking")
    events = [json.loads(line) for line in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    assert events == [{"type": "target_registered", "frame": 0, "id": 1}]


def test_a_crash_loses_nothing_already_written(tmp_path):
    script = f"""
import os, sys
sys.path.insert(0, {str(REPO / 'tests')!r})
from server_helpers import FakeEngine
from mhtrack.recorder import Recorder
engine = FakeEngine(n_targets=2, fps=10.0)
rec = Recorder({str(tmp_path / 'run')!r})
for _ in range(5):
    rec.write(engine.step())
rec.write_event({{"type": "state", "frame": 4, "state": "standby"}})
os._exit(3)   # no close, no flush at exit: as if the process had crashed
"""
    result = subprocess.run([sys.executable, "-c", script], timeout=60)
    assert result.returncode == 3
    rows = _rows(tmp_path / "run" / "tracks.csv")
    assert len(rows) == 1 + 5 * 2 and rows[-1][0] == "4"
    events = (tmp_path / "run" / "events.jsonl").read_text().splitlines()
    assert json.loads(events[-1])["state"] == "standby"


def test_refuses_to_overwrite_a_recording(tmp_path):
    Recorder(tmp_path / "run").close()
    with pytest.raises(FileExistsError, match="tracks.csv: a recording exists already"):
        Recorder(tmp_path / "run")
    with Recorder(tmp_path / "run", overwrite=True, meta={"fps": 12.5}) as rec:
        rec.write(Snapshot(frame=0, timestamp=0.0, targets=(TargetState(7, (1.0, 2.0, 0.0)),)))
    assert _rows(tmp_path / "run" / "tracks.csv")[1][:2] == ["0", "7"]
    assert json.loads((tmp_path / "run" / "run.json").read_text()) == {"fps": 12.5}


def test_replay_gives_back_what_was_recorded(tmp_path):
    fps = 30.0
    snaps = record_fake(tmp_path / "run", FakeEngine(n_targets=4, fps=fps), 60)
    replay = ReplayEngine(tmp_path / "run", trajectory_length=5)
    assert replay.fps == fps  # from run.json
    for original in snaps:
        got = replay.step()
        assert got.frame == original.frame and got.timestamp == pytest.approx(original.frame / fps)
        assert [t.id for t in got.targets] == [t.id for t in original.targets]
        for a, b in zip(got.targets, original.targets):
            assert a.position == pytest.approx(b.position, abs=1e-6)
            assert a.velocity == pytest.approx(b.velocity, abs=1e-6)
            assert (a.weights, a.state) == (b.weights, b.state)
            first = max(0, got.frame - 4)
            expected = [fake_position(a.id, f, fps)[:2] for f in range(first, got.frame + 1)]
            assert np.allclose(a.trajectory, expected, atol=1e-6)
        assert got.events == original.events
    assert replay.step() is None
    replay.reset()
    assert replay.step().frame == 0


def test_replay_keeps_frames_without_targets_and_reads_lighting_events(tmp_path):
    with Recorder(tmp_path / "run") as rec:
        rec.write(Snapshot(0, 0.0, (TargetState(1, (1.0, 1.0, 0.0)),)))
        rec.write(Snapshot(1, 0.04, ()))
        rec.write(Snapshot(2, 0.08, (), events=({"type": "lighting_change", "frame": 2, "camera": "cam0",
                                                 "from": "good", "to": "insufficient"},
                                                {"type": "zone_enter", "frame": 2, "zone": "a", "id": 1})))
        rec.write(Snapshot(3, 0.12, (TargetState(1, (1.5, 1.0, 0.0)),)))
    replay = ReplayEngine(tmp_path / "run", fps=25)
    frames = [replay.step() for _ in range(4)]
    assert [len(s.targets) for s in frames] == [1, 0, 0, 1]
    assert frames[2].lighting == {"cam0": "insufficient"} and frames[3].lighting == {"cam0": "insufficient"}
    # zone events are the replaying server's to raise, not repeated from the recording
    assert [e["type"] for e in frames[2].events] == ["lighting_change"]
    assert frames[3].targets[0].trajectory == ((1.5, 1.0),)  # the target was gone in between


@pytest.mark.parametrize("text, message", [
    ("frame,id,x,y\n0,1,2,3\n", "missing z, vx, vy, vz"),
    ("frame,id,x,y,z,vx,vy,vz\n0,1,2,3,0,0,0,0\n1,1,abc,3,0,0,0,0\n", "tracks.csv:3: not a number"),
    ("frame,id,x,y,z,vx,vy,vz,state\n0,1,2,3,0,0,0,0,flying\n", "tracks.csv:2: state must be one of"),
    ("frame,id,x,y,z,vx,vy,vz\n0,1,nan,3,0,0,0,0\n", "non-finite"),
    ("frame,id,x,y,z,vx,vy,vz\n", "holds no frame"),
])
def test_bad_recordings_are_named(tmp_path, text, message):
    (tmp_path / "tracks.csv").write_text(text)
    with pytest.raises(SourceError, match=message):
        ReplayEngine(tmp_path)


def test_bad_events_file_is_named(tmp_path):
    (tmp_path / "tracks.csv").write_text("frame,id,x,y,z,vx,vy,vz\n0,1,2,3,0,0,0,0\n")
    (tmp_path / "events.jsonl").write_text('{"type": "a", "frame": 0}\n{broken\n')
    with pytest.raises(SourceError, match=r"events.jsonl:2: not JSON"):
        ReplayEngine(tmp_path)
    with pytest.raises(SourceError, match="not a recording"):
        ReplayEngine(tmp_path / "missing")


def test_non_finite_targets_are_refused_where_they_are_made():
    nan, inf = float("nan"), float("inf")
    for kwargs in ({"position": (nan, 0.0, 0.0)}, {"position": (0.0, 0.0, 0.0), "velocity": (0, inf, 0)},
                   {"position": (0.0, 0.0, 0.0), "weights": (nan, 0.0)}):
        with pytest.raises(ValueError, match="must be finite"):
            TargetState(1, **kwargs)
    with pytest.raises(ValueError, match="state must be one of"):
        TargetState(1, (0.0, 0.0, 0.0), state="flying")


def test_bad_frame_rates_are_named(tmp_path):
    record_fake(tmp_path / "run", FakeEngine(), 2)
    (tmp_path / "run" / "run.json").write_text('{"fps": "fast"}')
    with pytest.raises(SourceError, match="fps must be a positive number"):
        ReplayEngine(tmp_path / "run")
    with pytest.raises(SourceError, match="frame rate must be positive"):
        ReplayEngine(tmp_path / "run", fps=-1.0)
    (tmp_path / "run" / "run.json").write_text('{"fps": 12}')
    assert ReplayEngine(tmp_path / "run").fps == 12.0


def test_a_recording_across_stop_and_start_never_repeats_a_frame_and_id(tmp_path):
    """The live service's start after a stop begins the source again at frame 0: that pass goes to
    a segment of its own, and replay plays the passes one after the other, never merged."""
    from server_helpers import client, running, wait_for
    engine = FakeEngine(n_targets=2, fps=100.0)
    with Recorder(tmp_path / "run", meta={"fps": engine.fps}) as rec:
        with running(engine, recorder=rec) as st, client(st) as c:
            assert wait_for(lambda: rec.frames_written >= 10)
            c.request("stop")
            first_pass = rec.frames_written
            c.request("start")
            assert wait_for(lambda: rec.frames_written >= first_pass + 5)
            c.request("stop")
    rows = _rows(tmp_path / "run" / "tracks.csv")
    header, rows = rows[0], rows[1:]
    segment = header.index("segment") if "segment" in header else None
    keys = [(r[segment] if segment is not None else "0", r[0], r[1]) for r in rows]
    assert len(set(keys)) == len(keys), "a (segment, frame, id) repeats"
    by_segment = {}
    for segment, frame, tid in keys:
        by_segment.setdefault(int(segment), []).append(int(frame))
    assert sorted(by_segment) == [0, 1] and engine.resets == 1
    for frames in by_segment.values():  # each pass from the source's frame 0, one frame after another
        assert sorted(set(frames)) == list(range(max(frames) + 1))
    events = [json.loads(line) for line in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    marks = [e for e in events if e["type"] == "segment_started"]
    assert marks == [{"type": "segment_started", "frame": 0, "segment": 1}]
    # the replay serves the first pass, then the second, each frame once
    replay = ReplayEngine(tmp_path / "run")
    served = []
    while (snap := replay.step()) is not None:
        served.append(snap)
    assert [s.frame for s in served] == sorted(set(by_segment[0])) + sorted(set(by_segment[1]))
    registered = [s.frame for s in served if any(e["type"] == "target_registered" for e in s.events)]
    assert registered == [0, 0]  # each pass registers its target once, at its frame 0
    second = served[len(set(by_segment[0]))]
    assert all(t.trajectory == (t.position[:2],) for t in second.targets)  # no path joined across passes


def test_a_torn_last_line_is_left_out_with_a_warning(tmp_path):
    """A power cut mid-write leaves a last line without its newline: replay and evaluate both read
    the recording without it, and say so."""
    from mhtrack.evaluation import read_events, read_tracks
    from mhtrack.recorder import RecordingWarning
    snaps = record_fake(tmp_path / "run", FakeEngine(n_targets=2, fps=10.0), 6)
    tracks, events = tmp_path / "run" / "tracks.csv", tmp_path / "run" / "events.jsonl"
    with tracks.open("a") as f:
        f.write("6,1,3.25")  # frame 6 cut short in its x
    with events.open("a") as f:
        f.write('{"type": "target_lost", "fra')
    with pytest.warns(RecordingWarning) as caught:
        replay = ReplayEngine(tmp_path / "run")
    said = [str(w.message) for w in caught]
    for where in ("tracks.csv:14", "events.jsonl:2"):
        assert any(f"{where}: the last line is cut short" in m for m in said), said
    served = [replay.step() for _ in range(6)]
    assert [s.frame for s in served] == [0, 1, 2, 3, 4, 5] and replay.step() is None
    assert [len(s.targets) for s in served] == [2] * 6
    assert [e for s in served for e in s.events] == [e for s in snaps for e in s.events]
    with pytest.warns(RecordingWarning, match=r"tracks.csv:14: the last line is cut short"):
        rows, segment = read_tracks(tracks)
    assert segment == 0 and rows.shape == (12, 5) and rows[:, 0].max() == 5
    np.testing.assert_allclose(rows[:, 2:5], [fake_position(int(i), int(f), 10.0) for f, i in rows[:, :2]],
                               atol=1e-6)
    with pytest.warns(RecordingWarning, match=r"events.jsonl:2: the last line is cut short"):
        assert read_events(events) == [{"type": "target_registered", "frame": 0, "id": 1}]


def test_fsync_makes_every_frame_durable(tmp_path, monkeypatch):
    """With [recorder] fsync, each frame's rows and events are on disk (flushed, then fsynced)
    before the next frame is written; without it, nothing is fsynced."""
    import os

    from mhtrack.config import RecorderConfig
    synced = []

    def fsync(fd):
        path = os.readlink(f"/proc/self/fd/{fd}")
        # a file's text as the flush has handed it to the OS; a folder (its new entries) as None
        synced.append((os.path.basename(path), None if os.path.isdir(path) else open(path).read()))

    monkeypatch.setattr("mhtrack.recorder.os.fsync", fsync)
    engine = FakeEngine(n_targets=2, fps=10.0)
    with Recorder(tmp_path / "plain") as rec:
        rec.write(engine.step())
    assert synced == []
    with Recorder(tmp_path / "run", settings=RecorderConfig(fsync=True)) as rec:
        assert ("run", None) in synced  # the new files' names are durable too
        for n in range(3):
            synced.clear()
            rec.write(engine.step())
            files = dict(synced)
            assert files["tracks.csv"].splitlines()[-1].startswith(f"{engine.frame},2,")
            assert "events.jsonl" in files
        synced.clear()
        rec.write_event({"type": "state", "frame": engine.frame, "state": "stopped"})
        assert [name for name, _ in synced] == ["events.jsonl"] and '"stopped"' in synced[0][1]


def test_the_run_folder_keeps_the_configuration_but_not_the_token(tmp_path, monkeypatch):
    """RUN/config.toml is the configuration in force, for anyone to read: the token is left blank,
    every other key is kept, and replay still takes the areas from it."""
    import dataclasses

    from mhtrack.apps import track
    from mhtrack.config import load_config, to_dict
    from server_helpers import make_scene

    class Engine(FakeEngine):  # the tracker's place, with what track.run asks of it
        def __init__(self, source, cfg, device=None, seed=0):
            super().__init__(n_targets=2, fps=source.fps, frames=3, cameras=source.camera_names)
            self.cfg, self.warnings = cfg, []
            self.areas = type("Areas", (), {"tracking": cfg.areas.tracking_area, "origin": "config"})

        def close(self):
            pass

    monkeypatch.setattr("mhtrack.pipeline.TrackerEngine", Engine)
    make_scene(tmp_path / "scene", 3, 25.0, n_targets=2, size=(64, 48))
    site = tmp_path / "site.toml"
    site.write_text('[areas]\ntracking_area = [0.5, 0.5, 5.5, 4.5]\n[server]\ntoken = "s3cret-t0ken"\nport = 7710\n'
                    '[recorder]\ntop_view = false\n')
    cfg = load_config(site)
    track.run(tmp_path / "scene", cfg, tmp_path / "run", progress=False)
    written = (tmp_path / "run" / "config.toml").read_text()
    assert "s3cret-t0ken" not in written
    kept = load_config(tmp_path / "run" / "config.toml")
    assert kept.server.token == "" and kept.server.port == 7710
    assert to_dict(kept) == to_dict(dataclasses.replace(cfg, server=dataclasses.replace(cfg.server, token="")))
    assert ReplayEngine(tmp_path / "run").cfg.areas.tracking_area == (0.5, 0.5, 5.5, 4.5)
