"""``mhtrack simulate --random``: random scenarios that validate, keep their ranges and render."""

import math
import tomllib

import numpy as np
import pytest

from mhtrack.apps.cli import main
from mhtrack.rig import coverage
from mhtrack.simulator.random_scenes import (FLOOR_PER_PERSON_M2, MIN_SEPARATION_M, Mix, random_scenario_text,
                                             write_random_suite)
from mhtrack.simulator.scenario import load_scenario, loads_scenario


def _pairs_beside(text: str) -> set[int]:
    """Ids of people drawn beside another: their path is another's, shifted by a fixed offset."""
    targets = tomllib.loads(text).get("target", [])
    beside = set()
    for a in targets:
        for b in targets:
            if a is not b and len(a["path"]) == len(b["path"]):
                pa, pb = np.array(a["path"]), np.array(b["path"])
                if np.array_equal(pa[:, 0], pb[:, 0]) and np.allclose(pa[:, 1:] - pb[:, 1:], (pa - pb)[0, 1:], atol=2e-3):
                    beside |= {a["id"], b["id"]}
    return beside


@pytest.mark.parametrize("seed", [0, 11])
def test_random_scenes_validate_and_keep_their_ranges(seed):
    mix = Mix()
    for index in range(12):
        text = random_scenario_text(seed, index, mix)
        assert text == random_scenario_text(seed, index, mix)  # a pure function of the seed
        sc = loads_scenario(text)
        sx, sy, sz = sc.room.size
        assert 3.0 <= sx <= 12.0 and 3.0 <= sy <= 10.0
        x0, y0, x1, y1 = sc.room.tracking_area
        assert 0.4 <= x0 <= 0.8 and x1 == pytest.approx(sx - x0, abs=0.011)
        assert 2 <= len(sc.cameras) <= 8
        for cam in sc.cameras:
            assert tuple(cam.resolution) in mix.resolutions
            assert 60.0 <= cam.hfov_deg <= 100.0
            assert 2.2 <= cam.position[2] <= 4.5 and cam.position[2] < sz
        area_m2 = (x1 - x0) * (y1 - y0)
        assert 1 <= len(sc.targets) <= max(1, int(area_m2 / FLOOR_PER_PERSON_M2))
        assert mix.frames[0] <= sc.scenario.frames <= mix.frames[1]
        assert all(0 < v for light in sc.lights for _, v in light.schedule)


def test_people_keep_apart_except_pairs_walking_beside_each_other():
    for index in range(10):
        text = random_scenario_text(3, index, Mix(people=(6, 12)))
        sc = loads_scenario(text)
        beside = _pairs_beside(text)
        frames = range(0, sc.scenario.frames, 2)
        for i, a in enumerate(sc.targets):
            for b in sc.targets[i + 1:]:
                if a.id in beside and b.id in beside:
                    continue
                for f in frames:
                    pa, pb = a.position(f), b.position(f)
                    if pa is not None and pb is not None:
                        assert np.linalg.norm(pa - pb) >= MIN_SEPARATION_M - 1e-3, (index, a.id, b.id, f)


def test_rigs_see_most_of_the_tracking_area_twice():
    mix = Mix()
    for index in range(8):
        sc = loads_scenario(random_scenario_text(5, index, mix))
        seen = coverage(sc.calibrated_cameras(), sc.room.tracking_area)
        if len(sc.cameras) < mix.cameras[1]:  # a rig of the most cameras may fall short, and says so
            assert np.mean(seen >= 2) >= mix.min_coverage


def test_mix_rejects_empty_ranges():
    with pytest.raises(ValueError, match="cameras"):
        Mix(cameras=(4, 2))


def test_cli_writes_a_suite_of_scenarios_that_load(tmp_path, capsys):
    out = tmp_path / "suite"
    assert main(["simulate", "--random", "3", "--seed", "9", "--mix", "suite", "--people", "2-4",
                 "--out", str(out)]) == 0
    files = sorted(out.glob("*.toml"))
    assert [f.name for f in files] == ["random_9_000.toml", "random_9_001.toml", "random_9_002.toml"]
    for f in files:
        sc = load_scenario(f)
        assert len(sc.cameras) <= 6 and 1 <= len(sc.targets) <= 4
    assert main(["simulate", "--random", "3", "--seed", "9", "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["simulate", "--random", "0", "--out", str(tmp_path / "none")]) == 2


@pytest.mark.render
def test_a_random_scene_renders(tmp_path):
    from mhtrack.simulator.writer import simulate
    path, = write_random_suite(tmp_path / "suite", 1, 4, Mix(resolutions=((160, 100),), people=(2, 3),
                                                                         present_share=1.0))
    sc = load_scenario(path)
    out = simulate(sc, tmp_path / "sim", 3, progress=False)
    gt = np.loadtxt(out / "gt.csv", delimiter=",", skiprows=1, ndmin=2)
    present = [t for t in sc.targets if t.position(0) is not None]
    assert len(present) >= 2 and len(gt[gt[:, 0] == 0]) == len(present)
    for cam in sc.cameras:
        assert len(list((out / cam.name).glob("*.png"))) == 3
    assert math.isfinite(float(np.loadtxt(out / "lighting.csv", delimiter=",", skiprows=1, usecols=2).mean()))
