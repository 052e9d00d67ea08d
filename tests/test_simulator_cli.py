"""``mhtrack simulate`` and ``mhtrack simulate-lighting``: the output folder format, exactly."""

import csv
import tomllib

import cv2
import numpy as np
import pytest

from conftest import REPO
from mhtrack.apps.cli import main
from mhtrack.camera import load_calibration
from mhtrack.simulator import scene
from mhtrack.simulator.render import INSUFFICIENT_BELOW, SATURATED_ABOVE, Renderer
from mhtrack.simulator.scenario import load_scenario
from test_simulator import TWO_TARGETS, tiny

pytestmark = pytest.mark.render


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


def test_simulate_writes_calibrations_images_ground_truth_and_lighting(tmp_path, capsys):
    text = tiny(TWO_TARGETS, scenario="", room="").replace("noise_gain = 0.0", "noise_gain = 1.0")
    text = text.replace("schedule = [[0, 1.0]]", "schedule = [[0, 1.0], [2, 1.0], [3, 0.05]]")
    (tmp_path / "s.toml").write_text(text)
    out = tmp_path / "run"
    assert main(["simulate", str(tmp_path / "s.toml"), "--out", str(out), "--frames", "4", "--masks"]) == 0
    assert "simulate tiny: 4 frames" in capsys.readouterr().err
    assert (out / "scenario.toml").read_text() == text
    data = tomllib.loads(text)
    for spec in data["camera"]:
        cam = load_calibration(out / "calibration" / f"{spec['name']}.yml")
        np.testing.assert_allclose(cam.centre, spec["position"], atol=1e-9)
        axis = np.subtract(spec["look_at"], spec["position"])
        np.testing.assert_allclose(cam.R[2], axis / np.linalg.norm(axis), atol=1e-9)
        assert cam.K[0, 0] == pytest.approx((160 / 2) / np.tan(np.radians(spec["hfov_deg"]) / 2))
        assert cam.K[0, 2] == 80 and cam.K[1, 2] == 60 and cam.R[0, 2] == pytest.approx(0, abs=1e-12)
        files = sorted(p.name for p in (out / spec["name"]).iterdir())
        assert files == [f"{f:06d}.png" for f in range(4)]
        img = cv2.imread(str(out / spec["name"] / "000001.png"))
        assert img.shape == (120, 160, 3) and img.dtype == np.uint8 and img.std() > 10
        mask = cv2.imread(str(out / "masks" / spec["name"] / "000001.png"), cv2.IMREAD_UNCHANGED)
        assert mask.shape == (120, 160) and set(np.unique(mask)) <= {0, 1, 2} and (mask > 0).any()
    # lossless and reproducible: the files hold exactly what the renderer gives for the seed
    with Renderer(load_scenario(tmp_path / "s.toml")) as r:
        again = r.render(2, labels=True)
    for m, spec in enumerate(data["camera"]):
        assert np.array_equal(cv2.imread(str(out / spec["name"] / "000002.png")), again.images[m])
        assert np.array_equal(cv2.imread(str(out / "masks" / spec["name"] / "000002.png"), cv2.IMREAD_UNCHANGED),
                              again.labels[m])
    gt = _rows(out / "gt.csv")
    assert gt[0] == ["frame", "id", "x", "y", "z"]
    expected = []
    for f in range(4):  # target 7 walks 1.2 -> 1.45 over frames 0..5; target 9 appears at frame 1
        expected.append((f, 7, 1.2 + 0.05 * f, 1.3))
        if f >= 1:
            expected.append((f, 9, 1.0 + 0.05 * (f - 1), 2.8))
    assert len(gt) - 1 == len(expected)
    for row, (f, i, x, y) in zip(gt[1:], expected):
        assert (int(row[0]), int(row[1])) == (f, i)
        assert [float(v) for v in row[2:]] == pytest.approx([x, y, 0.0], abs=1e-6)
    light = _rows(out / "lighting.csv")
    assert light[0] == ["frame", "camera", "intensity", "label"]
    assert [(int(r[0]), r[1]) for r in light[1:]] == [(f, c) for f in range(4) for c in ("cam0", "cam1")]
    by_frame = {(int(r[0]), r[1]): (float(r[2]), r[3]) for r in light[1:]}
    for c in ("cam0", "cam1"):
        assert by_frame[(0, c)][1] == "good" and by_frame[(3, c)][1] == "insufficient"
        assert by_frame[(3, c)][0] < 0.5 * by_frame[(0, c)][0]
        means = [cv2.imread(str(out / c / f"{f:06d}.png")).mean() for f in (0, 3)]
        assert means[1] < 0.5 * means[0]


def test_simulate_errors_are_one_line_and_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(tiny().replace("fps = 25", "fps = 25\nfsp = 3"))
    assert main(["simulate", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "scenario.fsp: unknown key (did you mean 'fps'?)" in err and "Traceback" not in err
    good = tmp_path / "good.toml"
    good.write_text(tiny())
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("keep me")
    assert main(["simulate", str(good), "--out", str(tmp_path / "other"), "--quiet"]) == 2
    assert "holds no simulator output" in capsys.readouterr().err
    assert (tmp_path / "other" / "notes.txt").exists()
    assert main(["simulate", str(good), "--out", str(tmp_path / "o"), "--frames", "1", "--quiet"]) == 0
    assert main(["simulate", str(good), "--out", str(tmp_path / "o"), "--frames", "1", "--quiet"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert main(["simulate", str(good), "--out", str(tmp_path / "o"), "--frames", "2", "--quiet",
                 "--overwrite"]) == 0
    assert len(list((tmp_path / "o" / "cam0").iterdir())) == 2
    assert main(["simulate", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "m")]) == 2


def test_thesis_scenarios_are_valid_and_as_the_thesis_describes():
    folder = REPO / "configs" / "scenarios"
    scenarios = {p.stem: load_scenario(p) for p in sorted(folder.glob("*.toml"))}
    assert len(scenarios) == 6
    for name, sc in scenarios.items():
        assert len(sc.cameras) == 4, name
        assert all(c.resolution == (752, 480) for c in sc.cameras), name
        for t in sc.targets:
            x0, y0, x1, y1 = sc.room.tracking_area
            inside = [x0 <= x <= x1 and y0 <= y <= y1 for _, x, y in t.path]
            assert any(inside), (name, t.id)
    counts = sorted(len(sc.targets) for sc in scenarios.values())
    assert counts == [2, 2, 3, 3, 4, 5]
    light = next(sc for sc in scenarios.values() if sc.scenario.frames == 1600)
    assert all(l.intensity(999) > 3 * l.intensity(1000) for l in light.lights)


def test_the_checks_beyond_the_thesis_are_groups_in_black_in_542s_room():
    """configs/checks: three people dressed as §5.4.2's, side by side 0.5 m apart, or appearing
    together at one frame 0.45 m apart."""
    folder = REPO / "configs" / "checks"
    checks = {p.stem: load_scenario(p) for p in sorted(folder.glob("*.toml"))}
    black = load_scenario(REPO / "configs" / "scenarios" / "s5_4_2_black_clothing.toml")
    assert set(checks) == {"row_of_three", "group_appears_at_once"}
    for name, sc in checks.items():
        assert sc.scenario.name == name
        assert [c.position for c in sc.cameras] == [c.position for c in black.cameras], name
        assert [_appearance(t) for t in sc.targets] == [_appearance(t) for t in black.targets], name
    row = [np.array(t.path[0][1:]) for t in checks["row_of_three"].targets]
    assert np.allclose([np.linalg.norm(row[i + 1] - row[i]) for i in range(2)], 0.5)
    group = checks["group_appears_at_once"].targets
    assert len({t.path[0][0] for t in group}) == 1
    start = [np.array(t.path[0][1:]) for t in group]
    assert np.allclose([np.linalg.norm(a - b) for i, a in enumerate(start) for b in start[i + 1:]], 0.45, atol=0.01)


def _appearance(t):
    return (t.shirt, t.trousers, t.skin, t.hair, t.height)


def test_thesis_scenarios_have_the_identical_and_black_targets():
    folder = REPO / "configs" / "scenarios"
    sc = {p.stem: load_scenario(p) for p in folder.glob("*.toml")}
    five = next(s for s in sc.values() if len(s.targets) == 5)
    looks = [_appearance(t) for t in five.targets]
    assert len(set(looks)) == 4  # exactly two identical
    crossing = next(s for s in sc.values() if len(s.targets) == 2 and s.scenario.frames != 1600)
    a, b = crossing.targets
    assert _appearance(a) == _appearance(b)
    frames = range(crossing.scenario.frames)
    gaps = [np.linalg.norm(a.position(f) - b.position(f)) for f in frames
            if a.position(f) is not None and b.position(f) is not None]
    corners = scene.figure_box(a, 200, crossing.scenario.fps)
    body_width = np.linalg.norm(corners[2] - corners[0])
    assert min(gaps) - body_width < 0.1  # under 10 cm between the bodies
    black = [s for s in sc.values() if len(s.targets) == 3 and all(max(t.shirt) < 50 for t in s.targets)]
    assert len(black) == 1


def test_simulate_lighting_writes_labelled_balanced_images(tmp_path):
    out = tmp_path / "light"
    assert main(["simulate-lighting", "--out", str(out), "--count", "24", "--resolution", "64", "48",
                 "--seed", "3", "--quiet"]) == 0
    rows = _rows(out / "labels.csv")
    assert rows[0] == ["file", "label", "intensity", "light_scale", "gain", "noise_gain"]
    assert len(rows) == 25
    labels = [r[1] for r in rows[1:]]
    assert set(labels) == {"insufficient", "good", "saturated"}
    v_means = {}
    for r in rows[1:]:
        img = cv2.imread(str(out / r[0]))
        assert img.shape == (48, 64, 3)
        intensity = float(r[2])
        expected = "insufficient" if intensity < INSUFFICIENT_BELOW else \
            "saturated" if intensity > SATURATED_ABOVE else "good"
        assert r[1] == expected
        v_means.setdefault(r[1], []).append(cv2.cvtColor(img, cv2.COLOR_BGR2HSV)[..., 2].mean())
    assert max(v_means["insufficient"]) < min(v_means["good"]) + 10
    assert np.mean(v_means["insufficient"]) < np.mean(v_means["good"]) < np.mean(v_means["saturated"])
    # everything derives from the seed
    again = tmp_path / "again"
    assert main(["simulate-lighting", "--out", str(again), "--count", "24", "--resolution", "64", "48",
                 "--seed", "3", "--quiet"]) == 0
    assert _rows(again / "labels.csv") == rows
    assert np.array_equal(cv2.imread(str(again / rows[5][0])), cv2.imread(str(out / rows[5][0])))


def test_simulate_takes_a_shipped_scenario_by_name_and_as_an_option(tmp_path, capsys):
    """``--scenario NAME`` as demo and experiment-fusion take it; the positional file still works."""
    name = "s5_2_3_three_targets_small_area"
    out = tmp_path / "sim"
    assert main(["simulate", "--scenario", name, "--out", str(out), "--frames", "1", "--quiet"]) == 0
    assert (out / "scenario.toml").read_text() == (REPO / "configs" / "scenarios" / f"{name}.toml").read_text()
    assert sorted(p.name for p in (out / "cam0").iterdir()) == ["000000.png"]
    assert main(["simulate", "--scenario", "no_such_scene", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "no scenario 'no_such_scene'; shipped: " in err and name in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exc:  # two different scenarios: a usage error
        main(["simulate", "other.toml", "--scenario", name, "--out", str(tmp_path / "y")])
    assert exc.value.code == 2 and "SCENARIO given twice" in capsys.readouterr().err
