"""The start suite runner: the people standing at the start of a tiny suite, found or not, then
from the cache."""

import json

import pytest

from bench import accuracy, start
from test_bench_accuracy import scenario_text


def test_start_and_tracking_rows_do_not_share_a_cache_key():
    assert accuracy.source_hash() != accuracy.source_hash(start.__file__)


def test_aggregate_sums_the_scenes():
    rows = [{"people": 3, "found": 2, "missed": 1, "false": 1}, {"people": 1, "found": 1, "missed": 0, "false": 0},
            {"people": 0, "found": 0, "missed": 0, "false": 2}]
    assert start.aggregate(rows) == {"scenes": 3, "people": 4, "found": 3, "missed": 1, "false": 3, "recall": 0.75}
    assert start.aggregate([])["recall"] is None


def test_frames_are_refused(capsys, tmp_path):
    assert start.main(["--suite", str(tmp_path), "--frames", "5"]) == 2
    assert "only frame 0 is rendered" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.render
def test_tiny_suite_finds_the_people_standing_then_from_the_cache(tmp_path, monkeypatch):
    """Two people stand apart in an open room seen by four cameras from the first frame."""
    suite = tmp_path / "suite"
    suite.mkdir()
    (suite / "a_standing.toml").write_text(scenario_text("standing", 3, [
        [[0, 2.0, 2.5], [49, 2.0, 2.5]], [[0, 4.0, 3.8], [49, 4.0, 3.8]]]))
    (suite / "b_bad.toml").write_text("[scenario]\nframes = 0\n")
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(start.tempfile, "tempdir", str(scratch))
    out = tmp_path / "out"
    lines = []
    report = start.run_suite(suite, out, log=lines.append)

    assert [r["name"] for r in report["scenes"]] == ["a_standing"]
    assert [s["name"] for s in report["skipped"]] == ["b_bad"]
    assert not any(scratch.iterdir())
    row = json.loads((out / "start.json").read_text())["scenes"][0]
    assert (row["frames"], row["cameras"], row["people"]) == (1, 4, 2)
    assert (row["found"], row["missed"], row["false"]) == (2, 0, 0), row
    assert report["aggregates"] == {"scenes": 1, "people": 2, "found": 2, "missed": 0, "false": 0, "recall": 1.0}
    md = (out / "start.md").read_text()
    assert "| a_standing | 4 | 6 x 6 | 2 | 2 | 0 | 0 |" in md and "b_bad" in md

    def no_render(*args, **kwargs):
        raise AssertionError("a cached scene was rendered again")

    monkeypatch.setattr(start, "simulate", no_render)
    assert start.run_suite(suite, out, log=lines.append)["scenes"] == report["scenes"]
