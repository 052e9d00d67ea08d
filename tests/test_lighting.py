import cv2
import numpy as np
import pytest

from mhtrack.robustness.lighting import (CLASSES_3, LIGHT_CHANGE_LOG, LightChangeDetector, LightingClassifier,
                                         LightingModelError, StableClasses, median_brightness,
                                         confusion_matrix, train, v_histogram)


def test_v_histogram_matches_opencv(rng):
    img = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    for bins in (8, 32, 256):
        v = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)[..., 2]
        ref = cv2.calcHist([v], [0], None, [bins], [0, 256]).ravel()
        np.testing.assert_allclose(v_histogram(img, bins), ref / ref.sum())


def _images(rng, n):
    """Textured images whose true intensity (mean V / 255, before clipping) sets the label:
    insufficient below 0.2, saturated above 0.75."""
    feats, labels = [], []
    for _ in range(n):
        level = rng.uniform(0.02, 1.3)
        texture = rng.uniform(0.3, 1.7, (24, 32, 1)) * rng.uniform(0.5, 1.0, (1, 1, 3))
        img = np.clip(texture * level * 255 / texture.max(axis=2, keepdims=True).mean(), 0, 255).astype(np.uint8)
        labels.append("insufficient" if level < 0.2 else "saturated" if level > 0.75 else "good")
        feats.append(v_histogram(img, 32))
    return np.array(feats), np.array(labels)


@pytest.mark.slow
def test_svm_separates_the_three_classes(rng, tmp_path):
    x, y = _images(rng, 900)
    model = train(x[:600], y[:600], seed=1)
    assert model.classes == CLASSES_3
    pred = model.predict(x[600:])
    m = confusion_matrix(y[600:], pred, model.classes)
    assert np.trace(m) / m.sum() >= 0.97
    model.save(tmp_path / "m.json")
    back = LightingClassifier.load(tmp_path / "m.json")
    assert back.predict(x[600:]) == pred
    with pytest.raises(ValueError, match="expects 32-bin histograms, got 16"):
        back.predict(np.ones((1, 16)) / 16)


def test_bad_model_files(tmp_path):
    (tmp_path / "a.json").write_text("{not json")
    with pytest.raises(LightingModelError, match="a.json: not a lighting model"):
        LightingClassifier.load(tmp_path / "a.json")
    (tmp_path / "b.json").write_text('{"format": "sklearn-pickle"}')
    with pytest.raises(LightingModelError, match="retrain it"):
        LightingClassifier.load(tmp_path / "b.json")
    with pytest.raises(LightingModelError, match="cannot read"):
        LightingClassifier.load(tmp_path / "none.json")


def test_a_lamp_ramping_over_two_seconds_gives_one_class_change(rng):
    """25 fps, classified every frame: the light falls from good to insufficient over 50 frames,
    with camera noise making the class flicker near the threshold."""
    det = StableClasses(n_cameras=2, stability_frames=10)
    intensity = np.concatenate([np.full(40, 0.5), np.linspace(0.5, 0.1, 50), np.full(60, 0.1)])
    changes = []
    for f, level in enumerate(intensity):
        classes = ["insufficient" if level + rng.normal(0, 0.03) < 0.2 else "good" for _ in range(2)]
        changes += [(f, *c) for c in det.update(classes)]
    assert sorted((c[1], c[2], c[3]) for c in changes) == [(0, "good", "insufficient"), (1, "good", "insufficient")]
    assert all(40 < c[0] < 110 for c in changes)


def test_class_flicker_shorter_than_the_window_is_no_change():
    det = StableClasses(1, 5)
    seq = ["good"] * 6 + ["saturated", "good"] * 10 + ["saturated"] * 4 + ["good"] * 3
    assert [c for s in seq for c in det.update([s])] == []
    assert det.state == ["good"]


@pytest.mark.slow
@pytest.mark.render
def test_shipped_model_on_fresh_simulated_images(tmp_path):
    """The shipped model (mhtrack train-light --count 3000 --seed 0) on 400 images of other scenes
    (seed 99): at least 97 % right."""
    from mhtrack.robustness.lighting import read_training_set
    from mhtrack.simulator.lighting import generate_lighting_images
    model = LightingClassifier.load()
    data = generate_lighting_images(tmp_path / "imgs", 400, seed=99, resolution=(188, 120), progress=False)
    x, y = read_training_set(data, model.bins)
    m = confusion_matrix(y, model.predict(x), model.classes)
    assert np.trace(m) / m.sum() >= 0.97, m


@pytest.mark.slow
def test_bad_ok_good_variant_trains(tmp_path):
    from mhtrack.robustness.lighting import read_training_set, train_and_evaluate
    from mhtrack.simulator.lighting import generate_lighting_images
    data = generate_lighting_images(tmp_path / "imgs", 240, seed=5, resolution=(94, 60), progress=False)
    x, y = read_training_set(data, 32, "bad-ok-good")
    assert set(y) == {"bad", "ok", "good"}
    model, m, accuracy = train_and_evaluate(x, y, 0.25, seed=0)
    assert model.classes == ("bad", "ok", "good") and m.sum() == 60 and accuracy > 0.7


def _histograms(values: np.ndarray, bins: int = 32) -> np.ndarray:
    """(M, bins) normalised V histograms of (M, n) values in [0, 1], binned as the kernel does."""
    idx = np.minimum((values * 256).astype(int), 255) * bins // 256
    return np.stack([np.bincount(row, minlength=bins) for row in idx]) / values.shape[1]


def test_median_brightness_is_the_median_of_the_values(rng):
    values = np.clip(rng.gamma(4.0, 0.08, (5, 20000)) * rng.uniform(0.3, 1.5, (5, 1)), 0, 1)
    got = median_brightness(_histograms(values))
    np.testing.assert_allclose(got, np.median(values, axis=1), atol=1.0 / 32)


def test_steady_light_at_any_level_gives_no_change_however_noisy(rng):
    """50 readings per level, brightness noise of 4 % and people walking through the view (a
    tenth of it darker for a while): no change, even where the class would flip."""
    for level in (0.05, 0.15, 0.3, 0.7, 0.72, 1.0):
        det = LightChangeDetector(3, 6)
        for f in range(50):
            b = level * np.exp(rng.normal(0, 0.04, 3)) * (0.93 if 20 <= f < 35 else 1.0)
            assert det.update(b) == [], (level, f)


def test_a_drop_is_one_change_and_flicker_none(rng):
    det = LightChangeDetector(2, 6)
    levels = np.concatenate([np.full(20, 0.5), np.full(40, 0.06)])
    changes = [(f, *c) for f, b in enumerate(levels) for c in det.update(np.full(2, b) * np.exp(rng.normal(0, 0.02, 2)))]
    assert [(c[1]) for c in changes] == [0, 1] and all(20 + 5 <= c[0] <= 20 + 6 for c in changes)
    assert all(abs(np.log(c[3] / 0.06)) < 0.1 for c in changes)  # the level is the new light's
    det = LightChangeDetector(1, 6)
    flicker = [0.5] * 10 + ([0.15] * 3 + [0.5] * 4) * 5
    assert [c for b in flicker for c in det.update([b])] == []


def test_a_slow_ramp_gives_a_change_per_step_of_light():
    """1.0 -> 0.35 over 150 readings: each change is at least LIGHT_CHANGE_LOG from the last."""
    det = LightChangeDetector(1, 6)
    ramp = np.concatenate([np.full(10, 1.0), np.geomspace(1.0, 0.35, 150), np.full(30, 0.35)])
    changes = [c for b in ramp for c in det.update([b])]
    steps = [abs(np.log(after / before)) for _, before, after in changes]
    assert 2 <= len(changes) <= int(np.log(1 / 0.35) / LIGHT_CHANGE_LOG) and min(steps) > LIGHT_CHANGE_LOG
