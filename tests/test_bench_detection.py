"""The detection suite runner: both methods on a tiny suite, scored and aggregated, then from the
cache."""

import json

import numpy as np
import pytest

from bench import accuracy, detection
from test_bench_accuracy import scenario_text


def test_detection_and_tracking_rows_do_not_share_a_cache_key():
    assert accuracy.source_hash() != accuracy.source_hash(detection.__file__)


@pytest.mark.slow
@pytest.mark.render
def test_tiny_suite_both_methods_then_from_the_cache(tmp_path, monkeypatch):
    suite = tmp_path / "suite"
    suite.mkdir()
    (suite / "a_two.toml").write_text(scenario_text("two", 2, [[[0, 0.3, 2.0], [49, 3.0, 4.0]],
                                                               [[0, 5.7, 2.5], [49, 2.5, 1.5]]]))
    (suite / "b_bad.toml").write_text("[scenario]\nframes = 0\n")
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(detection.tempfile, "tempdir", str(scratch))
    out = tmp_path / "out"
    lines = []
    report = detection.run_suite(suite, out, log=lines.append)

    assert [r["name"] for r in report["scenes"]] == ["a_two"]
    assert [s["name"] for s in report["skipped"]] == ["b_bad"]
    assert not any(scratch.iterdir())
    row = json.loads((out / "detection.json").read_text())["scenes"][0]
    assert (row["frames"], row["cameras"], row["people"]) == (50, 4, 2)
    for name in detection.METHODS:
        m = row[name]
        assert m["matches"] + m["misses"] == m["people"] > 0
        assert m["moda"] == pytest.approx(1 - (m["misses"] + m["false_positives"]) / m["people"])
        # two people walking apart in an open room, seen by four cameras: both methods find them
        assert m["moda"] > 0.6 and m["precision"] > 0.9, (name, m)
        assert report["aggregates"][name]["moda"] == pytest.approx(
            {"median": m["moda"], "p10": m["moda"], "min": m["moda"]})
    assert len([line for line in lines if line.startswith("[")]) == 1
    md = (out / "detection.md").read_text()
    assert "| a_two | 4 | 2 |" in md and "| map | moda |" in md and "b_bad" in md

    def no_render(*args, **kwargs):
        raise AssertionError("a cached scene was rendered again")

    monkeypatch.setattr(detection, "simulate", no_render)
    again = detection.run_suite(suite, out, log=lines.append)
    assert again["scenes"] == report["scenes"]
