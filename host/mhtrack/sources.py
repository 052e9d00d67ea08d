"""Frame sources: synchronised frame sets from a folder of per-camera videos or image sequences.

A source folder holds ``calibration/<camera>.yml`` (OpenCV FileStorage) and, per calibrated
camera, either an image sequence ``<camera>/<number>.png`` (also .jpg, .bmp; the number is the
frame) or a video ``<camera>.mkv`` (also .mp4, .avi). The simulator writes such folders, with the
frame rate in ``scenario.toml``.

A missing, unreadable or damaged frame never stops the source: that camera's image is ``None`` for
the frame and the problem is reported in :attr:`FrameSet.problems`; a camera that fails
``STOPPED_AFTER`` frames in a row is reported as stopped until it delivers again. A JPEG cut short
or with corrupt data is dropped, not used as far as it decodes: the garbage blocks of a part-decoded
view would be foreground to the background model, and what is detected in them ghosts.
"""

from __future__ import annotations

import os
import tempfile
import threading
import tomllib
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from mhtrack.camera import CalibrationError, Camera, load_calibration_dir
from mhtrack.health import camera_state
from mhtrack.snapshot import SourceError

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp")
VIDEO_EXTENSIONS = (".mkv", ".mp4", ".avi")
DEFAULT_FPS = 25.0
STOPPED_AFTER = 5
# libjpeg reports a file cut short or corrupt entropy-coded data only as a warning printed on
# stderr (jerror.h: JWRN_JPEG_EOF; JWRN_HIT_MARKER, JWRN_EXTRANEOUS_DATA, JWRN_HUFF_BAD_CODE, ...)
# and OpenCV returns the part-decoded image as if it were whole, so the warnings are read back
# from stderr while the frames decode. (A flip in a coefficient's value bits leaves the code
# lengths intact: no decoder can see it.)
DAMAGE_WARNINGS = ("Corrupt JPEG data", "Premature end of JPEG file")
_STDERR_LOCK = threading.Lock()  # file descriptor 2 is the process's: one capture at a time


@dataclass
class FrameSet:
    """The frames of all cameras at one instant.

    Attributes:
        index: frame number.
        images: one (H, W, 3) uint8 BGR image per camera, ``None`` where it could not be read.
        problems: one message per camera that failed this frame.
    """

    index: int
    images: list
    problems: list = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return all(img is not None for img in self.images)


@contextmanager
def _stderr_captured():
    """What is written to file descriptor 2 (C libraries included) inside the block: a list of
    lines, filled when the block ends (and left empty where descriptor 2 is closed)."""
    lines: list[str] = []
    with _STDERR_LOCK, tempfile.TemporaryFile() as sink:
        try:
            saved = os.dup(2)
        except OSError:
            yield lines
            return
        os.dup2(sink.fileno(), 2)
        try:
            yield lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            lines.extend(sink.read().decode(errors="replace").splitlines(keepends=True))


def _decoded(fn, *args):
    """``fn(*args)`` with stderr captured: (its result, the lines that are the decoder's
    :data:`DAMAGE_WARNINGS`); whatever else was written goes on to stderr."""
    with _stderr_captured() as printed:
        result = fn(*args)
    damage = [line for line in printed if any(w in line for w in DAMAGE_WARNINGS)]
    rest = "".join(line for line in printed if line not in damage)
    if rest:
        os.write(2, rest.encode())
    return result, damage


class _ImageSequence:
    def __init__(self, folder: Path):
        self.files = {}
        for p in folder.iterdir():
            if p.suffix.lower() in IMAGE_EXTENSIONS and p.stem.isdigit():
                self.files[int(p.stem)] = p
        if not self.files:
            raise SourceError(f"{folder}: no numbered images ({', '.join(IMAGE_EXTENSIONS)})")
        self.first = min(self.files)
        self.count = max(self.files) - self.first + 1

    def read(self, index: int):
        path = self.files.get(self.first + index)
        if path is None:
            return None, f"frame {self.first + index} missing"
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            return None, f"{path.name} unreadable"
        return img, None


class _Video:
    def __init__(self, path: Path):
        self.path = path
        self.cap = cv2.VideoCapture(str(path))
        if not self.cap.isOpened():
            raise SourceError(f"{path}: cannot open the video")
        self.count = int(self.cap.get(cv2.CAP_PROP_FRAME_COUNT)) or 0
        self.fps = float(self.cap.get(cv2.CAP_PROP_FPS)) or None
        self.next = 0

    def read(self, index: int):
        if index != self.next:
            self.cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, img = self.cap.read()
        self.next = index + 1
        if not ok or img is None:
            return None, f"frame {index} unreadable"
        return img, None


class FolderSource:
    """Synchronised frame sets of a source folder.

    Args:
        folder: the source folder.
        camera_names: cameras to use (default: every calibrated camera; each must have frames).
        calibration: calibration folder (default ``folder/calibration``).
    """

    def __init__(self, folder, camera_names=(), calibration=None):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise SourceError(f"{self.folder}: source folder not found")
        try:
            cameras = load_calibration_dir(Path(calibration) if calibration else self.folder / "calibration")
        except CalibrationError as exc:
            raise SourceError(str(exc)) from None
        by_name = {c.name: c for c in cameras}
        unknown = [n for n in camera_names if n not in by_name]
        if unknown:
            raise SourceError(f"{self.folder}: no calibration for camera(s) {', '.join(unknown)}; "
                              f"calibrated: {', '.join(by_name)}")
        chosen = [by_name[n] for n in camera_names] if camera_names else cameras
        self.cameras: list[Camera] = []
        self._readers = []
        for cam in chosen:
            reader = self._reader(cam.name)
            if reader is None:
                # a calibrated camera left out without a word would leave the rig a view short
                # and its floor seen by fewer cameras than the user planned
                hint = "" if camera_names else "; to track without it, name the cameras to use ([cameras] names)"
                raise SourceError(f"{self.folder}: no frames for calibrated camera {cam.name!r} "
                                  f"(expected {cam.name}/000000.png or {cam.name}.mkv){hint}")
            self.cameras.append(cam)
            self._readers.append(reader)
        self.frame_count = max(r.count for r in self._readers)
        self.fps = self._fps()
        self._failures = [0] * len(self.cameras)
        self._pool = ThreadPoolExecutor(max_workers=min(8, len(self.cameras)), thread_name_prefix="mhtrack-read")
        self._check_sizes()
        self.notes: list[str] = []
        self._native = list(self.cameras)
        self._resample_to_one_size()

    def _reader(self, name: str):
        folder = self.folder / name
        if folder.is_dir():
            return _ImageSequence(folder)
        for ext in VIDEO_EXTENSIONS:
            if (self.folder / f"{name}{ext}").is_file():
                return _Video(self.folder / f"{name}{ext}")
        return None

    def _fps(self) -> float:
        scenario = self.folder / "scenario.toml"
        if scenario.is_file():
            try:
                fps = tomllib.loads(scenario.read_text(encoding="utf-8")).get("scenario", {}).get("fps")
                if isinstance(fps, (int, float)) and fps > 0:
                    return float(fps)
            except (tomllib.TOMLDecodeError, OSError):
                pass
        for r in self._readers:
            if getattr(r, "fps", None):
                return r.fps
        return DEFAULT_FPS

    def _check_sizes(self) -> None:
        for cam, reader in zip(self.cameras, self._readers):
            for i in range(min(reader.count, 10)):
                (img, _), _ = _decoded(reader.read, i)  # a damaged frame is reported when read
                if img is not None:
                    if img.shape[:2] != (cam.height, cam.width):
                        raise SourceError(f"{self.folder}: camera {cam.name} delivers {img.shape[1]}x{img.shape[0]} "
                                          f"images but is calibrated for {cam.width}x{cam.height}")
                    break

    def _resample_to_one_size(self) -> None:
        """The kernels process all views at one image size: where the cameras differ, every view
        is resized to the smallest width and the smallest height among them (the cheapest size
        that enlarges none), each calibration with its images (:meth:`Camera.resampled`)."""
        sizes = {(c.width, c.height) for c in self.cameras}
        if len(sizes) == 1:
            return
        w, h = min(s[0] for s in sizes), min(s[1] for s in sizes)
        changed = [f"{c.name} from {c.width}x{c.height}" for c in self.cameras if (c.width, c.height) != (w, h)]
        self.cameras = [c.resampled(w, h) if (c.width, c.height) != (w, h) else c for c in self.cameras]
        self.notes.append(f"the cameras differ in image size; every view is processed at {w}x{h} "
                          f"({', '.join(changed)})")

    @property
    def camera_names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def camera_states(self) -> list[str]:
        """Each camera's state after the last frame set read (:func:`mhtrack.health.camera_state`):
        up, lagging (it failed its last frames) or stopped (``STOPPED_AFTER`` or more in a row)."""
        return [camera_state(n, STOPPED_AFTER) for n in self._failures]

    def read(self, index: int) -> FrameSet:
        """The frame set ``index`` (0-based); unreadable images are ``None`` with a problem noted.
        The cameras' files are decoded in parallel (OpenCV releases the GIL while it decodes)."""
        def one(reader):
            return reader.read(index) if index < reader.count else (None, "past its last frame")
        results, damage = _decoded(lambda: list(self._pool.map(one, self._readers)))
        if damage:
            self._blame(index, results)
        images, problems = [], []
        for k, (cam, native, (img, problem)) in enumerate(zip(self.cameras, self._native, results)):
            if img is not None and img.shape[:2] != (native.height, native.width):
                img, problem = None, (f"frame {index} is {img.shape[1]}x{img.shape[0]}, "
                                      f"not {native.width}x{native.height}")
            elif img is not None and native is not cam:
                img = cv2.resize(img, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
            if img is None:
                self._failures[k] += 1
                note = " (camera stopped)" if self._failures[k] == STOPPED_AFTER else ""
                problems.append(f"camera {cam.name}: {problem}{note}")
            else:
                self._failures[k] = 0
            images.append(img)
        return FrameSet(index, images, problems)

    def _blame(self, index: int, results: list) -> None:
        """The decoder warned of damage while the cameras' images of frame ``index`` decoded in
        parallel, naming no file: each image is decoded again alone, and where the decoder warns
        again its entry of ``results`` becomes (None, problem)."""
        for k, reader in enumerate(self._readers):
            if isinstance(reader, _ImageSequence) and results[k][0] is not None:
                path = reader.files[reader.first + index]
                _, damage = _decoded(cv2.imread, str(path), cv2.IMREAD_COLOR)
                if damage:
                    results[k] = (None, f"{path.name} is damaged (decoder: {damage[0].strip()})")

    def __len__(self) -> int:
        return self.frame_count

    def __iter__(self):
        for i in range(self.frame_count):
            yield self.read(i)


def stack_frames(frame_set: FrameSet, cameras) -> tuple[np.ndarray, np.ndarray]:
    """(M, H, W, 3) uint8 frames for the device, with black images where a camera failed, and the
    (M,) bool mask of the cameras that delivered."""
    ok = np.array([img is not None for img in frame_set.images])
    h, w = cameras[0].height, cameras[0].width
    frames = np.zeros((len(cameras), h, w, 3), np.uint8)
    for k, img in enumerate(frame_set.images):
        if img is not None:
            frames[k] = img
    return frames, ok
