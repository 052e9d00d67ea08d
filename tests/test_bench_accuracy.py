"""The accuracy suite runner: the failure breakdown on hand-made runs, and a tiny suite end to end."""

import json

import numpy as np
import pytest

from bench import accuracy
from mhtrack.evaluation import evaluate

FPS = 25.0


def _rows(ident, frames, x, y):
    """(F, 5) rows frame, id, x, y, z of someone standing at (x, y) during ``frames``."""
    frames = np.asarray(list(frames), float)
    return np.column_stack([frames, np.full_like(frames, ident), np.full_like(frames, x),
                            np.full_like(frames, y), np.zeros_like(frames)])


def _sorted(*parts):
    rows = np.vstack(parts)
    return rows[np.lexsort((rows[:, 1], rows[:, 0]))]


def _hand_made_run():
    """Five people and six tracks, 10 cm off the truth where they follow someone:
    1 enters at frame 10 and is first matched at 20; 2 is tracked for frames 0-29 and lost for 30-49;
    3's track changes id at frame 20 (one switch); 4 is never matched; 5 is first matched 30 frames
    (1.2 s) after entering; track 900 follows nobody for frames 5-14."""
    gt = _sorted(_rows(1, range(10, 60), 1, 1), _rows(2, range(0, 50), 3, 3), _rows(3, range(0, 40), 5, 1),
                 _rows(4, range(0, 10), 5, 5), _rows(5, range(0, 60), 1, 3))
    tracks = _sorted(_rows(100, range(20, 60), 1.1, 1), _rows(200, range(0, 30), 3.1, 3),
                     _rows(300, range(0, 20), 5.1, 1), _rows(301, range(20, 40), 5.1, 1),
                     _rows(500, range(30, 60), 1.1, 3), _rows(900, range(5, 15), 3, 5))
    return gt, tracks


@pytest.mark.slow
def test_failure_breakdown_counts_each_kind():
    gt, tracks = _hand_made_run()
    b = accuracy.failure_breakdown(gt, tracks, FPS)
    assert b == {"entry_missed_frames": 10 + 10 + 30, "never_matched_people": 1,
                 "entry_delays": [10, 0, 0, 30], "late_people": 1, "lost_frames": 20,
                 "ghost_frames": 10, "pure_ghost_tracks": 1, "switches": 1,
                 # everyone stands still; track 900 is 2 m from person 4, the only one it could be beside
                 "displaced_frames": 0, "still_missed_frames": 70, "edge_missed_frames": 0}
    # the kinds split py-motmetrics's counts, nothing counted twice or left out
    metrics, _ = evaluate(gt, tracks)
    assert b["entry_missed_frames"] + b["lost_frames"] == metrics["misses"]
    assert b["ghost_frames"] == metrics["false_positives"]
    assert b["switches"] == metrics["id_switches"]


def test_breakdown_tells_tracks_beside_people_people_on_their_spot_and_at_the_edge():
    """A walks from (2, 5) at 5 cm a frame, followed exactly for frames 0-19 and 0.7 m to the side
    for 20-39; B stands 0.1 m inside the area's edge, never tracked; C stands at (8, 8), tracked for
    frames 0-9 only; track 40 stands at (5, 8), 3 m from anyone, for frames 0-9."""
    walk = np.arange(40.0)
    a = np.column_stack([walk, np.full(40, 1.0), 2 + 0.05 * walk, np.full(40, 5.0), np.zeros(40)])
    a_track = a.copy()
    a_track[:, 1] = 10
    a_track[20:, 3] += 0.7
    gt = _sorted(a, _rows(2, range(20), 5, 0.1), _rows(3, range(20), 8, 8))
    tracks = _sorted(a_track, _rows(30, range(10), 8, 8), _rows(40, range(10), 5, 8))
    b = accuracy.failure_breakdown(gt, tracks, FPS, area=(0, 0, 10, 10))
    assert (b["lost_frames"], b["entry_missed_frames"], b["ghost_frames"]) == (20 + 10, 20, 20 + 10)
    assert b["displaced_frames"] == 20  # A's track beside A; track 40 beside nobody
    assert b["still_missed_frames"] == 20 + 10  # B and C; A had walked 1 m when first missed
    assert b["edge_missed_frames"] == 20  # B
    assert accuracy.failure_breakdown(gt, tracks, FPS)["edge_missed_frames"] == 0  # no area given


def test_total_breakdown_sums_scenes_and_pools_delays():
    gt, tracks = _hand_made_run()
    one = accuracy.failure_breakdown(gt, tracks, FPS)
    perfect = accuracy.failure_breakdown(gt[gt[:, 1] == 2], _rows(200, range(0, 50), 3, 3), FPS)
    assert perfect["entry_delays"] == [0] and perfect["lost_frames"] == perfect["ghost_frames"] == 0
    total = accuracy.total_breakdown([one, perfect])
    assert total["entry_missed_frames"] == 50 and total["switches"] == 1 and total["late_people"] == 1
    assert total["entry_delay_median"] == 0.0 and total["entry_delay_max"] == 30  # of [10, 0, 0, 30, 0]


def test_cached_row_needs_the_same_key(tmp_path):
    path = tmp_path / "scenes" / "a.json"
    key = accuracy.cache_key("[scenario]\n", 40, "code")
    accuracy.store_row(path, key, {"name": "a"})
    assert accuracy.cached_row(path, key) == {"name": "a"}
    assert accuracy.cached_row(path, accuracy.cache_key("[scenario]\n", 41, "code")) is None
    assert accuracy.cached_row(tmp_path / "missing.json", key) is None


def test_a_folder_without_scenarios_is_one_line_naming_it(tmp_path, capsys):
    assert accuracy.main(["--suite", str(tmp_path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(tmp_path) in err and "no scenario files" in err


CAMERAS = ((0.1, 0.1), (5.9, 0.1), (5.9, 5.9), (0.1, 5.9))
LIGHTS = ((1.5, 1.5), (4.5, 1.5), (1.5, 4.5), (4.5, 4.5))


def scenario_text(name: str, seed: int, paths: list[list[list[float]]], frames: int = 50) -> str:
    """A 6 x 6 m room, four corner cameras at 376 x 240, one person per path ([frame, x, y] keys)."""
    parts = [f'[scenario]\nname = "{name}"\nframes = {frames}\nseed = {seed}\n',
             "[room]\nsize = [6.0, 6.0, 3.0]\ntracking_area = [0.5, 0.5, 5.5, 5.5]\n"]
    parts += [f'[[camera]]\nname = "cam{i}"\nresolution = [376, 240]\nposition = [{x}, {y}, 2.9]\n'
              f"look_at = [3.0, 3.0, 0.9]\nhfov_deg = 80.0\n" for i, (x, y) in enumerate(CAMERAS)]
    parts += [f"[[light]]\nposition = [{x}, {y}, 2.95]\nschedule = [[0, 0.35]]\n" for x, y in LIGHTS]
    shirts = ([200, 40, 40], [40, 90, 200])
    parts += [f"[[target]]\nid = {k + 1}\nshirt = {shirts[k]}\npath = {path}\n" for k, path in enumerate(paths)]
    return "\n".join(parts)


@pytest.mark.slow
@pytest.mark.render
def test_tiny_suite_end_to_end_then_from_the_cache(tmp_path, monkeypatch):
    suite = tmp_path / "suite"
    suite.mkdir()
    (suite / "a_one.toml").write_text(scenario_text("one", 1, [[[0, 0.3, 2.0], [49, 2.8, 2.5]]]))
    (suite / "b_two.toml").write_text(scenario_text("two", 2, [[[0, 0.3, 2.0], [49, 3.0, 4.0]],
                                                               [[0, 5.7, 2.5], [49, 2.5, 1.5]]], frames=60))
    (suite / "c_bad.toml").write_text("[scenario]\nframes = 0\n")
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(accuracy.tempfile, "tempdir", str(scratch))  # where the scenes are rendered
    out = tmp_path / "out"
    lines = []
    report = accuracy.run_suite(suite, out, log=lines.append)

    assert [r["name"] for r in report["scenes"]] == ["a_one", "b_two"]
    assert [s["name"] for s in report["skipped"]] == ["c_bad"]
    assert "c_bad.toml" in report["skipped"][0]["error"] and "\n" not in report["skipped"][0]["error"]
    assert not any(scratch.iterdir())  # the rendered images are gone
    assert (out / "runs" / "b_two" / "tracks.csv").is_file()

    saved = json.loads((out / "accuracy.json").read_text())
    rows = saved["scenes"]
    assert [(r["frames"], r["cameras"], r["people"], r["resolution"]) for r in rows] == \
        [(50, 4, 1, "376x240"), (60, 4, 2, "376x240")]
    assert all(r["frame_sets_per_s"] == pytest.approx(r["frames"] / r["track_s"]) for r in rows)
    assert all(r["idf1"] > 0 and r["worst_sigma_m"] > 0 for r in rows)  # the people were tracked
    agg = saved["aggregates"]
    for key in ("mota", "idf1"):
        v = np.array([r[key] for r in rows])
        assert agg[key] == pytest.approx({"median": np.median(v), "p10": np.percentile(v, 10), "min": v.min()})
    assert agg["switches_per_scene"] == pytest.approx(np.mean([r["id_switches"] for r in rows]))
    assert agg["worst_sigma_m_median"] == pytest.approx(np.median([r["worst_sigma_m"] for r in rows]))
    assert agg["worst_scene"] == min(rows, key=lambda r: r["mota"])["name"]
    for r in rows:
        b = r["breakdown"]
        assert b["entry_missed_frames"] + b["lost_frames"] == r["misses"]
        assert b["ghost_frames"] == r["false_positives"] and b["switches"] == r["id_switches"]
    assert saved["breakdown"]["entry_missed_frames"] == sum(r["breakdown"]["entry_missed_frames"] for r in rows)
    assert len([line for line in lines if line.startswith("[")]) == 2  # a progress line per scene run
    md = (out / "accuracy.md").read_text()
    assert "| a_one | 4 | 376x240 | 1 |" in md and "## Failures by kind" in md and "c_bad" in md
    assert (out / "accuracy.png").stat().st_size > 10_000
    assert [r["name"] for r in accuracy.plot_order(rows)] == [r["name"] for r in sorted(rows, key=lambda r: r["mota"])]

    def no_render(*args, **kwargs):
        raise AssertionError("a cached scene was rendered again")

    monkeypatch.setattr(accuracy, "simulate", no_render)
    again = accuracy.run_suite(suite, out, log=lines.append)
    assert again["scenes"] == report["scenes"] and again["aggregates"] == report["aggregates"]
