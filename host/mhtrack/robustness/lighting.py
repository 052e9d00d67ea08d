"""Lighting conditions by machine learning (thesis §4.5.2–4.5.3) and light-change events (§4.5.4).

The feature of an image is the normalised N-bin histogram of its V channel (V = max(B, G, R),
bin = V * N // 256, as the pre-processing kernel counts it). A multi-class linear SVM
(scikit-learn's ``LinearSVC``, one-vs-rest) on standardised features classifies it as
insufficient / good / saturated, or bad / ok / good in the variant of §4.5.3. The trained model
is stored as plain JSON (classes, scaler, weights): no pickled code is ever loaded, and a model
file made by another scikit-learn version still loads as the same numbers.

A light change is a change of the image over time, not of its class: :class:`LightChangeDetector`
follows each camera's median brightness and reports a change where it moves by more than
``LIGHT_CHANGE_LOG`` (in log) from the level it settled at and stays away for ``stability_frames``
readings. Steady light gives no change at any level, however close to a class boundary, and a
lamp that flickers for less than the window none; a drop gives one. :class:`StableClasses` keeps
each camera's lighting class, which the fusion reads, with the same window, so that a view whose
brightness sits on a class boundary does not flip its class at every frame.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

CLASSES_3 = ("insufficient", "good", "saturated")
CLASSES_BAD_OK_GOOD = ("bad", "ok", "good")
MODEL_FORMAT = "mhtrack-lighting-svm/1"
DEFAULT_MODEL = "lighting_svm.json"


class LightingModelError(ValueError):
    """A lighting model or training set that cannot be used; the message names the file."""


def v_histogram(image_bgr: np.ndarray, bins: int) -> np.ndarray:
    """(bins,) float64 normalised histogram of V = max(B, G, R) of a (H, W, 3) uint8 image."""
    v = np.asarray(image_bgr).max(axis=2).astype(np.int64)
    h = np.bincount((v * bins // 256).ravel(), minlength=bins).astype(np.float64)
    return h / max(1.0, h.sum())


def normalise_counts(counts: np.ndarray) -> np.ndarray:
    """(..., N) histogram counts (the pre-processing kernel's V histogram) -> normalised features."""
    c = np.asarray(counts, dtype=np.float64)
    return c / np.maximum(c.sum(axis=-1, keepdims=True), 1.0)


@dataclass
class LightingClassifier:
    """A trained linear multi-class SVM over V histograms.

    Attributes:
        classes: class names, in the order of the rows of ``coef``.
        bins: N, the feature's histogram size.
        mean, scale: (N,) standardisation of the features.
        coef: (C, N) and intercept (C,): one-vs-rest decision functions.
    """

    classes: tuple[str, ...]
    bins: int
    mean: np.ndarray
    scale: np.ndarray
    coef: np.ndarray
    intercept: np.ndarray
    info: dict

    def decision(self, features: np.ndarray) -> np.ndarray:
        """(n, C) decision values of (n, N) normalised histograms."""
        x = (np.atleast_2d(features) - self.mean) / self.scale
        return x @ self.coef.T + self.intercept

    def predict(self, features: np.ndarray) -> list[str]:
        """Class names of (n, N) normalised histograms."""
        f = np.atleast_2d(features)
        if f.shape[1] != self.bins:
            raise ValueError(f"the lighting model expects {self.bins}-bin histograms, got {f.shape[1]} "
                             f"(set lighting.bins = {self.bins} or train a model with {f.shape[1]} bins)")
        return [self.classes[i] for i in np.argmax(self.decision(f), axis=1)]

    def classify(self, image_bgr: np.ndarray) -> str:
        return self.predict(v_histogram(image_bgr, self.bins))[0]

    # persistence ------------------------------------------------------------------------------

    def to_json(self) -> str:
        return json.dumps({"format": MODEL_FORMAT, "classes": list(self.classes), "bins": self.bins,
                           "mean": self.mean.tolist(), "scale": self.scale.tolist(),
                           "coef": self.coef.tolist(), "intercept": self.intercept.tolist(),
                           "info": self.info}, indent=1)

    def save(self, path: str | Path) -> None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(self.to_json(), encoding="utf-8")

    @classmethod
    def load(cls, path: str | Path | None = None) -> "LightingClassifier":
        """Load a model file; ``None`` or empty: the model shipped with mhtrack."""
        if not path:
            text = (resources.files("mhtrack.data") / DEFAULT_MODEL).read_text(encoding="utf-8")
            where = f"the shipped model {DEFAULT_MODEL}"
        else:
            where = str(path)
            try:
                text = Path(path).read_text(encoding="utf-8")
            except OSError as exc:
                raise LightingModelError(f"{where}: cannot read the lighting model ({exc.strerror})") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise LightingModelError(f"{where}: not a lighting model (invalid JSON: {exc.msg}); models are "
                                     f"written by 'mhtrack train-light'") from None
        if not isinstance(data, dict) or data.get("format") != MODEL_FORMAT:
            found = data.get("format") if isinstance(data, dict) else None
            raise LightingModelError(f"{where}: format {found!r} is not {MODEL_FORMAT!r}; "
                                     f"retrain it with 'mhtrack train-light'")
        try:
            model = cls(tuple(data["classes"]), int(data["bins"]), np.array(data["mean"], float),
                        np.array(data["scale"], float), np.array(data["coef"], float),
                        np.array(data["intercept"], float), dict(data.get("info", {})))
        except (KeyError, TypeError, ValueError) as exc:
            raise LightingModelError(f"{where}: malformed lighting model ({exc})") from None
        c, n = len(model.classes), model.bins
        if model.mean.shape != (n,) or model.scale.shape != (n,) or model.intercept.shape != (c,) or \
                model.coef.shape != (c, n):
            raise LightingModelError(f"{where}: inconsistent array shapes in the lighting model")
        return model


def configured_model(settings) -> LightingClassifier:
    """The classifier that the ``[lighting]`` settings name (``model``; empty: the shipped one);
    :class:`LightingModelError` where it reads other histograms than of ``bins`` bins."""
    model = LightingClassifier.load(settings.model)
    if model.bins != settings.bins:
        raise LightingModelError(f"{settings.model or 'the shipped lighting model'} expects {model.bins}-bin "
                                 f"histograms and lighting.bins is {settings.bins}: set lighting.bins = "
                                 f"{model.bins} or train a model with {settings.bins} bins")
    return model


def train(features: np.ndarray, labels, seed: int = 0, c: float = 10.0) -> LightingClassifier:
    """Fit the linear multi-class SVM on (n, N) normalised histograms and their class names."""
    import sklearn
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import LinearSVC
    x = np.asarray(features, dtype=np.float64)
    y = np.asarray(labels)
    found = set(y.tolist())
    known = next((c for c in (CLASSES_3, CLASSES_BAD_OK_GOOD) if found <= set(c)), tuple(sorted(found)))
    classes = tuple(k for k in known if k in found)
    if len(classes) < 2:
        raise LightingModelError(f"training needs images of at least two classes, got {classes}")
    scaler = StandardScaler().fit(x)
    svm = LinearSVC(C=c, random_state=seed, max_iter=20000).fit(scaler.transform(x), y)
    order = [list(svm.classes_).index(k) for k in classes]
    coef, intercept = svm.coef_, svm.intercept_
    if len(classes) == 2:  # LinearSVC keeps one decision function for two classes
        coef, intercept = np.vstack([-coef, coef]), np.array([-intercept[0], intercept[0]])
    return LightingClassifier(classes, x.shape[1], scaler.mean_, np.where(scaler.scale_ > 0, scaler.scale_, 1.0),
                              coef[order], intercept[order],
                              {"samples": int(len(y)), "seed": int(seed), "C": c, "sklearn": sklearn.__version__})


def bad_ok_good(intensity: float, insufficient_below: float, saturated_above: float) -> str:
    """The 3-class variant of §4.5.3 from the true intensity: ``bad`` where the view is too dark,
    ``ok`` where it is dim (within the lowest 40 % of the good range) or saturated, ``good``
    in between."""
    if intensity < insufficient_below:
        return "bad"
    if intensity > saturated_above or intensity < insufficient_below + 0.4 * (saturated_above - insufficient_below):
        return "ok"
    return "good"


def read_training_set(folder: str | Path, bins: int, variant: str = "three"):
    """Features (n, bins) and labels of a folder with ``labels.csv`` (``file,label[,intensity]``)
    and the images it names (``mhtrack simulate-lighting`` writes such folders). ``variant``:
    ``three`` (insufficient / good / saturated, the ``label`` column) or ``bad-ok-good`` (from the
    ``intensity`` column)."""
    import cv2
    from mhtrack.simulator.render import INSUFFICIENT_BELOW, SATURATED_ABOVE
    folder = Path(folder)
    path = folder / "labels.csv"
    try:
        rows = list(csv.DictReader(path.open(encoding="utf-8")))
    except OSError as exc:
        raise LightingModelError(f"{path}: cannot read ({exc.strerror})") from None
    feats, labels = [], []
    for i, row in enumerate(rows, start=2):
        need = ("file", "label") if variant == "three" else ("file", "intensity")
        if any(row.get(k) in (None, "") for k in need):
            raise LightingModelError(f"{path}:{i}: needs columns {', '.join(need)}")
        img = cv2.imread(str(folder / row["file"]), cv2.IMREAD_COLOR)
        if img is None:
            raise LightingModelError(f"{path}:{i}: cannot read image {row['file']}")
        feats.append(v_histogram(img, bins))
        if variant == "three":
            labels.append(row["label"])
        else:
            try:
                labels.append(bad_ok_good(float(row["intensity"]), INSUFFICIENT_BELOW, SATURATED_ABOVE))
            except ValueError:
                raise LightingModelError(f"{path}:{i}: intensity {row['intensity']!r} is not a number") from None
    if not feats:
        raise LightingModelError(f"{path}: no images")
    return np.array(feats), np.array(labels)


def train_and_evaluate(features, labels, holdout: float = 0.25, seed: int = 0):
    """Train on a random (1 - holdout) share and test on the rest; returns the model (refitted on
    everything), the held-out confusion matrix and its accuracy."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(labels))
    n_test = max(1, int(round(holdout * len(labels))))
    test, fit = order[:n_test], order[n_test:]
    model = train(features[fit], labels[fit], seed)
    m = confusion_matrix(labels[test], model.predict(features[test]), model.classes)
    final = train(features, labels, seed)
    final.info.update(holdout_accuracy=float(np.trace(m) / m.sum()), holdout_images=int(m.sum()))
    return final, m, float(np.trace(m) / m.sum())


def confusion_matrix(truth, predicted, classes) -> np.ndarray:
    """(C, C) counts: row = true class, column = predicted class."""
    index = {k: i for i, k in enumerate(classes)}
    m = np.zeros((len(classes), len(classes)), int)
    for t, p in zip(truth, predicted):
        m[index[t], index[p]] += 1
    return m


def format_confusion(m: np.ndarray, classes) -> str:
    width = max(len(c) for c in classes) + 2
    lines = ["true \\ predicted".ljust(width + 4) + "".join(c.rjust(width) for c in classes)]
    for c, row in zip(classes, m):
        lines.append(c.ljust(width + 4) + "".join(str(v).rjust(width) for v in row))
    acc = np.trace(m) / max(1, m.sum())
    lines.append(f"accuracy {100 * acc:.2f} % on {m.sum()} held-out images")
    return "\n".join(lines)


LIGHT_CHANGE_LOG = 0.2  # a change of the median brightness by more than ~22 % is a change of light


def median_brightness(histograms: np.ndarray) -> np.ndarray:
    """(M,) median V in (0, 1] of (M, N) normalised V histograms (bin k holds V in [k/N, (k+1)/N)),
    interpolated within the median's bin: people who cover less than half of a view barely move it."""
    h = np.asarray(histograms, np.float64)
    n = h.shape[1]
    cum = np.cumsum(h, axis=1) / np.maximum(h.sum(axis=1, keepdims=True), 1e-12)
    k = np.minimum(np.argmax(cum >= 0.5, axis=1), n - 1)
    below = np.where(k > 0, np.take_along_axis(cum, np.maximum(k - 1, 0)[:, None], 1)[:, 0], 0.0)
    inside = np.take_along_axis(h, k[:, None], 1)[:, 0] / np.maximum(h.sum(axis=1), 1e-12)
    frac = np.where(inside > 0, (0.5 - below) / np.maximum(inside, 1e-12), 0.5)
    return np.maximum((k + np.clip(frac, 0.0, 1.0)) / n, 0.5 / n)


class LightChangeDetector:
    """Per-camera light changes from the median brightness over time.

    ``update(brightness)`` takes each camera's median V (:func:`median_brightness`) and returns the
    changes confirmed now as ``(camera index, level before, level now)``. The first reading is a
    camera's level; a reading more than ``LIGHT_CHANGE_LOG`` from it in log starts a candidate
    change, confirmed once ``stability_frames`` readings in a row stay that far on the same side;
    the level is then the last reading. A slow ramp gives one change per ~22 % of brightness.
    """

    def __init__(self, n_cameras: int, stability_frames: int):
        self.stability = int(stability_frames)
        self.level: list[float | None] = [None] * n_cameras
        self._run = [0] * n_cameras
        self._side = [0] * n_cameras

    def update(self, brightness) -> list[tuple[int, float, float]]:
        changes = []
        for m, b in enumerate(np.asarray(brightness, np.float64)):
            if self.level[m] is None:
                self.level[m] = float(b)
                continue
            d = float(np.log(b / self.level[m]))
            side = int(np.sign(d)) if abs(d) > LIGHT_CHANGE_LOG else 0
            if side == 0 or side != self._side[m]:
                self._side[m], self._run[m] = side, int(side != 0)
            else:
                self._run[m] += 1
            if self._run[m] >= self.stability:
                changes.append((m, self.level[m], float(b)))
                self.level[m], self._side[m], self._run[m] = float(b), 0, 0
        return changes


class StableClasses:
    """Per-camera lighting classes with a stability window.

    ``update(classes)`` takes one class name per camera and returns the class changes confirmed now
    as ``(camera index, old class, new class)``. A class becomes the camera's state only after
    ``stability_frames`` consecutive identical classifications; the first stable class of a camera
    is its initial state, not a change.
    """

    def __init__(self, n_cameras: int, stability_frames: int):
        self.stability = int(stability_frames)
        self.state: list[str | None] = [None] * n_cameras
        self._candidate: list[str | None] = [None] * n_cameras
        self._run = [0] * n_cameras

    def update(self, classes) -> list[tuple[int, str, str]]:
        changes = []
        for m, c in enumerate(classes):
            if c == self.state[m]:
                self._candidate[m], self._run[m] = None, 0
                continue
            if c == self._candidate[m]:
                self._run[m] += 1
            else:
                self._candidate[m], self._run[m] = c, 1
            if self._run[m] >= self.stability:
                if self.state[m] is not None:
                    changes.append((m, self.state[m], c))
                self.state[m], self._candidate[m], self._run[m] = c, None, 0
        return changes
