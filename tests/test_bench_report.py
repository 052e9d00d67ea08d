"""docs/benchmarks.md from python -m bench --json: each benchmark's latest run in its own section."""

import json

from bench import report
from bench.harness import Record, save_json


def _record(name, benchmark, ms):
    return Record(name=name, size="4x752x480", device="dev", ours_ms=ms, ours_spread_ms=0.1, reference="cv",
                  reference_ms=2 * ms, reference_spread_ms=0.2, speedup=2.0, bytes=10**6,
                  bandwidth_fraction=0.5, benchmark=benchmark)


def _result(tmp_path, device, name, date, records):
    path = tmp_path / name
    save_json(records, path, device, 20.0, date=date)
    return path


def test_a_result_carries_its_machine_date_and_commit(tmp_path, device):
    path = _result(tmp_path, device, "a.json", "2026-12-23T10:00:00Z", [_record("bgsub K=5", "bgsub", 30.0)])
    result = report.load(path)
    assert result["date"] == "2026-12-23T10:00:00Z" and device.info.label in result["machine"]
    assert "commit" in result and result["bandwidth_gbs"] == 20.0
    assert result["records"][0]["benchmark"] == "bgsub"


def test_each_benchmark_takes_its_latest_run_and_the_other_sections_stay(tmp_path, device):
    older = _result(tmp_path, device, "old.json", "2026-12-20T09:00:00Z",
                    [_record("bgsub K=5", "bgsub", 40.0), _record("tvl1 opencv", "tvl1", 90.0)])
    newer = _result(tmp_path, device, "new.json", "2026-12-23T10:00:00Z", [_record("bgsub K=5", "bgsub", 30.0)])
    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n\n## accuracy\n\nby hand\n\n## bgsub\n\npasted\n\n## simulator\n\npasted too\n",
                   encoding="utf-8")
    assert report.main([str(newer), str(older), "--doc", str(doc)]) == 0
    text = doc.read_text(encoding="utf-8")
    assert text.startswith("# Benchmarks\n\n## accuracy\n\nby hand\n\n## bgsub\n\n`python -m bench bgsub`, ")
    assert "2026-12-23T10:00:00Z" in text and "| bgsub K=5 | 4x752x480 | 30.00 ± 0.10 |" in text
    assert "40.00" not in text and "pasted\n" not in text  # the older bgsub run is in git history only
    assert "\n\n## simulator\n\npasted too\n\n## tvl1\n\n" in text  # kept; a new section at the end
    assert "| tvl1 opencv | 4x752x480 | 90.00 ± 0.10 |" in text and "copy bandwidth (read + write): 20.0 GB/s" in text


def test_a_file_of_the_older_harness_is_refused_in_one_line(tmp_path, capsys):
    old = tmp_path / "old.json"
    old.write_text(json.dumps([{"name": "bgsub"}]), encoding="utf-8")
    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n", encoding="utf-8")
    assert report.main([str(old), "--doc", str(doc)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a result of python -m bench --json" in err
    assert doc.read_text(encoding="utf-8") == "# Benchmarks\n"
