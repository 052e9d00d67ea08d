import dataclasses
import math
import subprocess
import sys
import typing

import pytest

from conftest import REPO
from mhtrack.config import (Config, ConfigError, describe_keys, documented_toml, dump_toml, from_dict,
                            load_config, to_dict, with_value)


def test_defaults_are_the_thesis_values():
    cfg = Config()
    assert cfg.detector.occupancy_threshold == 0.4  # tuned for silhouettes, see config.py
    assert cfg.occlusion.visibility_threshold == 0.5  # lowered for crowds as §3.5.4 advises, see config.py
    assert cfg.tracker.box_size == (0.2, 0.3, 1.8)
    assert cfg.background.hs_bins == (10, 10)
    assert (cfg.fusion.speed_threshold, cfg.fusion.distance_threshold, cfg.fusion.heading_threshold_deg) \
        == (0.025, 0.5, 25.0)
    assert cfg.tracker.min_views == 2 and cfg.detector.min_views == 3  # see config.py
    assert cfg.server.host == "127.0.0.1"


def test_default_toml_is_current_and_documents_every_key():
    text = (REPO / "configs" / "default.toml").read_text()
    assert text == documented_toml(), "configs/default.toml is stale: mhtrack config --defaults > it"
    cfg = load_config(REPO / "configs" / "default.toml")
    assert cfg.fusion.rules == Config().fusion.rules
    assert dataclasses.replace(cfg, fusion=Config().fusion) == Config()
    for key, _, _, _, doc in describe_keys():
        section, name = key.split(".", 1)
        assert doc, key
        assert any(line.startswith(f"{name} = ") or line.startswith(f"# {name}:")
                   for line in text.split(f"[{section}]", 1)[1].splitlines()), key


def _one_problem(data) -> str:
    with pytest.raises(ConfigError) as info:
        from_dict(data, "test.toml")
    assert len(info.value.problems) == 1, info.value.problems
    return str(info.value)


def test_misspelt_key():
    msg = _one_problem({"tracker": {"particle_budgt": 100}})
    assert msg.startswith("test.toml: tracker.particle_budgt: unknown key (did you mean 'particle_budget'?)")
    assert "allowed:" in msg
    assert "unknown key" in _one_problem({"trackr": {}})


def test_wrong_type():
    msg = _one_problem({"detector": {"occupancy_threshold": "high"}})
    assert msg == "test.toml: detector.occupancy_threshold: expected a number, got str 'high'"
    assert "expected an integer, got bool" in _one_problem({"tracker": {"particle_budget": True}})
    assert "expected true or false" in _one_problem({"flow": {"enabled": 1}})
    assert "expected a list of 3 values" in _one_problem({"tracker": {"box_size": [0.2, 0.3]}})
    assert "expected a table" in _one_problem({"server": 5})


def test_out_of_range():
    msg = _one_problem({"occlusion": {"visibility_threshold": 1.5}})
    assert msg == "test.toml: occlusion.visibility_threshold: must be in [0.0, 1.0], got 1.5"
    assert "must be one of 'brownian', 'cwna'" in _one_problem({"tracker": {"motion_model": "kalman"}})
    assert "must be in (0.0, 1.0]" in _one_problem({"detector": {"occupancy_threshold": 0.0}})
    assert "tracker.box_size[2]" in _one_problem({"tracker": {"box_size": [0.2, 0.3, -1.0]}})
    assert "must be finite" in _one_problem({"tracker": {"likelihood_lambda": float("inf")}})


def test_several_problems_are_all_reported():
    with pytest.raises(ConfigError) as info:
        from_dict({"tracker": {"particle_budgt": 1, "penalty": "soft"}, "server": {"port": 0}})
    assert len(info.value.problems) == 3
    assert "3 problems" in str(info.value)


def test_cross_checks():
    assert "must lie inside areas.tracking_area" in _one_problem(
        {"areas": {"tracking_area": [0, 0, 3, 3], "detection_area": [0, 0, 4, 3]}})
    assert "tracking_area: needs xmin < xmax" in _one_problem({"areas": {"tracking_area": [3, 0, 1, 3],
                                                                      "detection_area": [0, 0, 1, 3]}})
    bad_rule = {"fusion": {"rule": [{"colour": "good", "flow": "good", "w_colour": 0.5, "w_flow": 0.2}]}}
    with pytest.raises(ConfigError, match="must be 1"):
        from_dict(bad_rule)


def test_fusion_rule_table():
    rules = [{"colour": c, "flow": f, "w_colour": 1.0 if c == "good" else 0.0,
              "w_flow": 0.0 if c == "good" else (1.0 if f == "good" else 0.0)}
             for c in ("bad", "good") for f in ("bad", "good")]
    cfg = from_dict({"fusion": {"rule": rules}})
    assert len(cfg.fusion.rules) == 4 and cfg.fusion.rules[3].w_colour == 1.0
    with pytest.raises(ConfigError, match=r"no rule for \(good, good\)"):
        from_dict({"fusion": {"rule": rules[:3]}})
    with pytest.raises(ConfigError, match="must be one of bad, good"):
        from_dict({"fusion": {"rule": [dict(rules[0], colour="ok")] + rules[1:]}})
    assert len(from_dict({"fusion": {"classes": "ternary"}}).fusion.rules) == 9


def test_dump_round_trip_and_with_value(tmp_path):
    cfg = with_value(Config(), "tracker.particle_budget", 500)
    assert cfg.tracker.particle_budget == 500
    path = tmp_path / "c.toml"
    path.write_text(dump_toml(cfg))
    assert load_config(path) == cfg
    assert to_dict(load_config(path)) == to_dict(cfg)
    with pytest.raises(ConfigError, match="must be in"):
        with_value(cfg, "tracker.particle_budget", 0)
    with pytest.raises(ConfigError, match="unknown key"):
        with_value(cfg, "nosection.x", 1)


def test_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[tracker\nparticle_budget = 3")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        load_config(bad)


def test_malformed_files_give_config_errors_not_tracebacks(tmp_path):
    """A file that is not UTF-8, a number too large for a float key, and an integer of more
    digits than Python converts each give a ConfigError naming the file or the key."""
    latin = tmp_path / "latin.toml"
    latin.write_bytes('[server]\ntoken = "caf\xe9"\n'.encode("latin-1"))
    with pytest.raises(ConfigError, match="latin.toml: not UTF-8 text"):
        load_config(latin)
    huge = tmp_path / "huge.toml"
    huge.write_text("[tracker]\nposition_noise = " + "9" * 400 + "\n")
    with pytest.raises(ConfigError, match="tracker.position_noise: must be finite, got an integer too large"):
        load_config(huge)
    longer = tmp_path / "longer.toml"
    longer.write_text("[tracker]\nparticle_budget = " + "9" * 5000 + "\n")
    with pytest.raises(ConfigError, match="longer.toml: not readable"):
        load_config(longer)


@pytest.mark.parametrize("key, absurd", [
    ("tracker.adapt_to_speed", 1e308), ("tracker.position_noise", 1e6), ("tracker.acceleration_noise", 1e9),
    ("tracker.likelihood_lambda", 1e300), ("tracker.min_views", 2147483648), ("tracker.loss_frames", 10**20),
    ("detector.confirm_frames", 10**9), ("server.queue_length", 10**20), ("server.max_clients", 10**9),
    ("server.max_line_bytes", 10**12), ("server.idle_timeout_s", 1e12), ("fusion.speed_threshold", 1e9),
    ("background.history", 10**400), ("tracker.vanish_frames", 2147483648), ("lighting.every_n_frames", 10**9),
], ids=lambda v: str(v)[:24])
def test_absurd_values_are_refused(key, absurd):
    """Keys whose size drives memory, time or the filters' arithmetic have an upper bound: an absurd
    value is refused with the range, not accepted to stop the engine or drop every connection."""
    with pytest.raises(ConfigError, match=f"{key}: must be in"):
        with_value(Config(), key, absurd)


def _number_keys(cls=Config, prefix=""):
    """(dotted key, metadata) of every integer and float key, in lists and in [[tables]] too."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp, key = hints[f.name], prefix + (f.metadata.get("toml_key") or f.name)
        item = typing.get_args(tp)[0] if typing.get_origin(tp) is tuple else tp
        if dataclasses.is_dataclass(item):
            yield from _number_keys(item, f"{key}.")
        elif item in (int, float):
            yield key, f.metadata


def test_every_number_key_has_finite_bounds():
    """An integer key sizes a buffer, a loop or a wait, a float one the filters' arithmetic or a
    distance on the floor: each has a finite lower and upper bound (or a list of choices)."""
    unbounded = [key for key, m in _number_keys() if not m.get("choices") and not all(
        m.get(end) is not None and math.isfinite(m[end]) for end in ("lo", "hi"))]
    assert unbounded == []
    assert {"areas.tracking_area", "fusion.rule.w_flow", "server.zone.polygon", "flow.lambda"} <= \
        {key for key, _ in _number_keys()}  # lists and [[tables]] too
    with pytest.raises(ConfigError, match=r"background.history: must be in \[1, 100000\]"):
        from_dict({"background": {"history": 10**400}})
    with pytest.raises(ConfigError, match=r"background.var_threshold: must be in \(0.0, 1000.0\]"):
        from_dict({"background": {"var_threshold": 1e300}})
    with pytest.raises(ConfigError, match=r"areas.tracking_area\[2\]: must be in \[-10000.0, 10000.0\]"):
        from_dict({"areas": {"tracking_area": [0.0, 0.0, 1e300, 5.0]}})
    zone = {"name": "cell", "polygon": [0.0, 0.0, 1.0, 0.0, 1.0, 1.0], "safety_distance": 1e300}
    with pytest.raises(ConfigError, match=r"server.zone\[0\].safety_distance: must be in \[0.0, 100.0\]"):
        from_dict({"server": {"zone": [zone]}})


def test_control_characters_in_strings_are_written_back_readable(tmp_path):
    odd = 'a\tb\n"c"\\d\x00e\x7f\x1bf\x85\u2028'
    cfg = with_value(Config(), "server.token", odd)
    for key, value in (("cameras.names", [odd, "cam\r1"]), ("cameras.calibration", "C:\\cal\x08"),
                       ("server.allowed_hosts", ["lab\x1f"]), ("device.name", "\x01gpu"),
                       ("server.zone", [{"name": "cell\n2", "polygon": [0.0, 0.0, 1.0, 0.0, 1.0, 1.0]}])):
        cfg = with_value(cfg, key, value)
    path = tmp_path / "c.toml"
    path.write_text(dump_toml(cfg), encoding="utf-8")
    assert load_config(path) == cfg


def test_strings_that_toml_cannot_hold_are_refused():
    """A lone surrogate (a non-UTF-8 byte of a command line read with surrogateescape) has no TOML
    spelling: refused, not written as a run's config.toml that cannot be encoded."""
    with pytest.raises(ConfigError, match="server.token: must be Unicode text"):
        with_value(Config(), "server.token", "s3\udcffcret")
    with pytest.raises(ConfigError, match=r"cameras.names\[1\]: must be Unicode text"):
        with_value(Config(), "cameras.names", ["cam0", "cam\ud800"])


@pytest.mark.parametrize("text", [
    "[tracker]\nparticle_budget = 1" + "0" * 400 + "\n",
    "[server]\ntoken = 1" + "0" * 400 + "\n",
    "[cameras]\ncalibration = [" + ", ".join(["1"] * 10000) + "]\n",
    "[tracker]\nparticle_budget = \"" + "x" * 10000 + "\"\n",
    "tracker = " + "9" * 4000 + "\n",
    "[fusion]\nrule = [{colour = \"" + "x" * 10000 + "\", flow = \"good\", w_colour = 1.0, w_flow = 0.0}]\n",
    "[tracker]\nbox_size = " + "[" * 5000 + "]" * 5000 + "\n",
    "x = " + "{a = " * 3000 + "1" + "}" * 3000 + "\n",
])
def test_a_bad_file_gives_short_lines(tmp_path, text):
    """However large or deep the bad value, each problem is one line of bounded length."""
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    lines = str(info.value).splitlines()
    assert len(lines) == max(1, len(info.value.problems) + (len(info.value.problems) > 1))
    assert all(len(line) < len(str(path)) + 200 for line in lines), lines[0][:300]


def test_cli_reports_one_clear_message(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[tracker]\nparticle_budget = -5\n")
    run = subprocess.run([sys.executable, "-m", "mhtrack", "config", "--check", str(bad)],
                         capture_output=True, text=True)
    assert run.returncode == 2
    assert run.stderr.strip() == f"mhtrack config: {bad}: tracker.particle_budget: must be in [1, 1000000], got -5"
    assert "Traceback" not in run.stderr
