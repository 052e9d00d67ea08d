"""Camera model: OpenCV's pinhole camera with distortion, and calibration file I/O.

A world point X (metres, z up) maps to the camera frame as ``Xc = R X + t`` and to a pixel by
OpenCV's distortion model (coefficients k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4]]]), exactly as
``cv2.projectPoints``. Calibrations are OpenCV FileStorage YAML/XML files with ``camera_matrix``,
``dist_coeffs`` (or ``distortion_coefficients``), ``rvec`` or ``R``, ``tvec``, ``image_width`` and
``image_height``; importers read the Wildtrack layout and VoxelPose's Campus/Shelf JSON.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

PACKED_FLOATS = 32  # must equal MHT_CAMERA_FLOATS in kernels/mhtrack.h
_SUPPORTED_DIST = (0, 4, 5, 8, 12)


class CalibrationError(ValueError):
    """A calibration file is missing, malformed or describes an impossible camera."""


def _as_dist(dist) -> np.ndarray:
    d = np.asarray(dist if dist is not None else [], dtype=np.float64).ravel()
    if d.size not in _SUPPORTED_DIST:
        if d.size == 14 and not np.any(d[12:]):
            d = d[:12]
        else:
            raise CalibrationError(f"distortion must have 0, 4, 5, 8 or 12 coefficients "
                                   f"(OpenCV order k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4); got {d.size}")
    out = np.zeros(12)
    out[:d.size] = d
    return out


@dataclass(frozen=True)
class Camera:
    """A calibrated camera.

    Attributes:
        name: camera name (file stem of its calibration).
        K: (3, 3) float64 intrinsic matrix, zero skew.
        dist: (12,) float64 distortion k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4 (zeros where unused).
        R: (3, 3) float64 world-to-camera rotation.
        t: (3,) float64 world-to-camera translation, metres.
        width, height: image size in pixels.
    """

    name: str
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int

    def __post_init__(self):
        K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        R = np.asarray(self.R, dtype=np.float64)
        if R.shape == (3,) or R.shape == (3, 1) or R.shape == (1, 3):
            R = cv2.Rodrigues(R.reshape(3, 1))[0]
        R = R.reshape(3, 3)
        t = np.asarray(self.t, dtype=np.float64).reshape(3)
        dist = _as_dist(self.dist)
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(R)) and np.all(np.isfinite(t))
                and np.all(np.isfinite(dist))):
            raise CalibrationError(f"camera {self.name!r}: non-finite calibration values")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1 or K[1, 0] or K[2, 0] or K[2, 1]:
            raise CalibrationError(f"camera {self.name!r}: camera_matrix must be [[fx,0,cx],[0,fy,cy],[0,0,1]] "
                                   f"with fx, fy > 0; got {K.tolist()}")
        if abs(K[0, 1]) > 1e-9:
            raise CalibrationError(f"camera {self.name!r}: skew is not supported by OpenCV's model "
                                   f"(camera_matrix[0][1] = {K[0, 1]})")
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
            raise CalibrationError(f"camera {self.name!r}: R is not a rotation matrix")
        with np.errstate(over="ignore"):
            in_float32 = all(np.all(np.isfinite(v.astype(np.float32))) for v in (K, t, dist))
        if not in_float32:  # the kernels compute in float32 (packed), where such values are inf
            raise CalibrationError(f"camera {self.name!r}: calibration values beyond ±3.4e38, the range of the "
                                   f"float32 numbers the device computes with")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise CalibrationError(f"camera {self.name!r}: image size must be positive, "
                                   f"got {self.width}x{self.height}")
        for key, value in (("K", K), ("R", R), ("t", t), ("dist", dist)):
            value.setflags(write=False)
            object.__setattr__(self, key, value)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    # geometry -------------------------------------------------------------------------------

    @property
    def centre(self) -> np.ndarray:
        """(3,) camera centre in world coordinates, metres: C = -R^T t."""
        return -self.R.T @ self.t

    @property
    def rvec(self) -> np.ndarray:
        """(3,) Rodrigues rotation vector of R."""
        return cv2.Rodrigues(self.R)[0].ravel()

    def resampled(self, width: int, height: int) -> "Camera":
        """The same camera seen through its images resized to ``width`` x ``height`` (cv2.resize):
        pixel centres map as u' = (u + 0.5) * sx - 0.5, so the focal lengths scale and the
        principal point moves with the centres; distortion acts before K and is unchanged."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, 0], K[0, 2] = K[0, 0] * sx, (K[0, 2] + 0.5) * sx - 0.5
        K[1, 1], K[1, 2] = K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5
        return Camera(self.name, K, self.dist.copy(), self.R.copy(), self.t.copy(), int(width), int(height))

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> camera-frame points (..., 3), metres."""
        p = np.asarray(points, dtype=np.float64)
        return p @ self.R.T + self.t

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points to pixels.

        Args:
            points: (..., 3) world coordinates, metres.
        Returns:
            pixels: (..., 2) float64 pixel coordinates (u right, v down); NaN where behind.
            in_front: (...,) bool, True where the point is in front of the camera (z_cam > 0).
        """
        pc = self.to_camera(points)
        z = pc[..., 2]
        in_front = z > 1e-12
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.where(in_front, pc[..., 0] / z, np.nan)
            y = np.where(in_front, pc[..., 1] / z, np.nan)
        k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = self.dist
        r2 = x * x + y * y
        r4 = r2 * r2
        radial = (1 + k1 * r2 + k2 * r4 + k3 * r4 * r2) / (1 + k4 * r2 + k5 * r4 + k6 * r4 * r2)
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r4
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r4
        u = self.K[0, 0] * xd + self.K[0, 2]
        v = self.K[1, 1] * yd + self.K[1, 2]
        return np.stack([u, v], axis=-1), in_front

    def pixel_rays(self, pixels: np.ndarray) -> np.ndarray:
        """Unit ray directions in world coordinates for distorted pixels.

        Args:
            pixels: (..., 2) pixel coordinates.
        Returns:
            (..., 3) float64 unit vectors from the camera centre through each pixel.
        """
        px = np.asarray(pixels, dtype=np.float64)
        flat = px.reshape(-1, 1, 2)
        # OpenCV's default is a fixed 5 iterations; iterate to convergence instead.
        undist = cv2.undistortPoints(flat, self.K, self._cv_dist(),
                                     criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12))
        d = np.concatenate([undist.reshape(-1, 2), np.ones((flat.shape[0], 1))], axis=1) @ self.R
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return d.reshape(px.shape[:-1] + (3,))

    def pixel_to_plane(self, pixels: np.ndarray, z: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Back-project pixels onto the horizontal plane at height ``z`` (the floor by default).

        Returns:
            points: (..., 3) world points, metres (NaN where the ray misses the plane).
            hit: (...,) bool, True where the ray meets the plane in front of the camera.
        """
        d = self.pixel_rays(pixels)
        c = self.centre
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (z - c[2]) / d[..., 2]
        hit = np.isfinite(s) & (s > 0)
        s = np.where(hit, s, np.nan)
        return c + s[..., None] * d, hit

    def in_image(self, pixels: np.ndarray) -> np.ndarray:
        """(...,) bool: pixel lies inside [0, width) x [0, height)."""
        p = np.asarray(pixels)
        return (p[..., 0] >= 0) & (p[..., 0] < self.width) & (p[..., 1] >= 0) & (p[..., 1] < self.height)

    def _cv_dist(self) -> np.ndarray:
        used = 12 if np.any(self.dist[8:]) else 8 if np.any(self.dist[5:8]) else 5
        return self.dist[:used].copy()

    def packed(self) -> np.ndarray:
        """(32,) float32 layout read by ``kernels/mhtrack.h`` (R, t, fx fy cx cy, dist, w, h)."""
        out = np.zeros(PACKED_FLOATS, dtype=np.float32)
        out[0:9] = self.R.ravel()
        out[9:12] = self.t
        out[12:16] = (self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2])
        out[16:28] = self.dist
        out[28:30] = (self.width, self.height)
        return out

    # construction -----------------------------------------------------------------------------

    @classmethod
    def look_at(cls, name: str, position, target, resolution, hfov_deg: float) -> "Camera":
        """Distortion-free camera at ``position`` looking at ``target`` with no roll (image up is
        towards +z), square pixels, principal point at the image centre and fx = (w/2)/tan(hfov/2)."""
        pos = np.asarray(position, dtype=np.float64)
        forward = np.asarray(target, dtype=np.float64) - pos
        if np.linalg.norm(forward) < 1e-9:
            raise CalibrationError(f"camera {name!r}: look_at equals position")
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        if np.linalg.norm(right) < 1e-9:  # looking straight down or up: pick +x as image right
            right = np.array([1.0, 0.0, 0.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        R = np.stack([right, down, forward])
        w, h = int(resolution[0]), int(resolution[1])
        if not 0 < hfov_deg < 180:
            raise CalibrationError(f"camera {name!r}: hfov_deg must be in (0, 180), got {hfov_deg}")
        f = (w / 2) / np.tan(np.radians(hfov_deg) / 2)
        K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]])
        return cls(name, K, np.zeros(5), R, -R @ pos, w, h)


# FileStorage I/O -----------------------------------------------------------------------------

def save_calibration(camera: Camera, path: str | Path) -> None:
    """Write ``camera`` as OpenCV FileStorage (YAML for .yml/.yaml, XML for .xml)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    if not fs.isOpened():
        raise CalibrationError(f"{path}: cannot open for writing")
    fs.write("image_width", camera.width)
    fs.write("image_height", camera.height)
    fs.write("camera_matrix", camera.K)
    fs.write("dist_coeffs", camera._cv_dist().reshape(1, -1))
    fs.write("R", camera.R)
    fs.write("rvec", camera.rvec.reshape(3, 1))
    fs.write("tvec", camera.t.reshape(3, 1))
    fs.release()


def _node_mat(fs: cv2.FileStorage, key: str, path: Path) -> np.ndarray | None:
    node = fs.getNode(key)
    if node.empty() or node.isNone():
        return None
    if node.isSeq():
        return np.array([node.at(i).real() for i in range(node.size())], dtype=np.float64)
    if node.isReal() or node.isInt():
        return np.array([node.real()])
    m = node.mat()
    if m is None:
        raise CalibrationError(f"{path}: '{key}' is not a matrix")
    return np.asarray(m, dtype=np.float64)


def load_calibration(path: str | Path, name: str | None = None) -> Camera:
    """Read a camera from an OpenCV FileStorage YAML/XML calibration file."""
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: calibration file not found")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # OpenCV raises SystemError for some parse errors
        raise CalibrationError(f"{path}: not a readable OpenCV FileStorage file ({exc})") from None
    if not fs.isOpened():
        raise CalibrationError(f"{path}: not a readable OpenCV FileStorage file")
    try:
        K = _node_mat(fs, "camera_matrix", path)
        dist = _node_mat(fs, "dist_coeffs", path)
        if dist is None:
            dist = _node_mat(fs, "distortion_coefficients", path)
        R = _node_mat(fs, "R", path)
        if R is None:
            R = _node_mat(fs, "rvec", path)
        t = _node_mat(fs, "tvec", path)
        w = _node_mat(fs, "image_width", path)
        h = _node_mat(fs, "image_height", path)
    finally:
        fs.release()
    missing = [k for k, v in (("camera_matrix", K), ("rvec or R", R), ("tvec", t),
                              ("image_width", w), ("image_height", h)) if v is None]
    if missing:
        raise CalibrationError(f"{path}: missing {', '.join(missing)}")
    try:
        return Camera(name or path.stem, K, dist, R, t, int(w.ravel()[0]), int(h.ravel()[0]))
    except CalibrationError as exc:
        raise CalibrationError(f"{path}: {exc}") from None
    except ValueError as exc:
        raise CalibrationError(f"{path}: wrong matrix shape ({exc})") from None


def load_calibration_dir(folder: str | Path) -> list[Camera]:
    """All ``*.yml``, ``*.yaml`` and ``*.xml`` calibrations of a folder, sorted by name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise CalibrationError(f"{folder}: calibration folder not found")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".yml", ".yaml", ".xml"))
    if not files:
        raise CalibrationError(f"{folder}: no .yml, .yaml or .xml calibration files")
    return [load_calibration(p) for p in files]


# importers ----------------------------------------------------------------------------------

def _xml_numbers(path: Path, tag: str) -> np.ndarray:
    root = ET.parse(path).getroot()
    node = root.find(tag)
    if node is None:
        raise CalibrationError(f"{path}: no <{tag}>")
    data = node.find("data")
    text = (data.text if data is not None else node.text) or ""
    try:
        return np.array([float(v) for v in text.split()], dtype=np.float64)
    except ValueError:
        raise CalibrationError(f"{path}: <{tag}> holds non-numbers") from None


def load_wildtrack(root: str | Path, image_size=(1920, 1080), unit_m: float = 0.01) -> list[Camera]:
    """Import a Wildtrack-style calibration: ``intrinsic_zero/intr_<cam>.xml`` (``camera_matrix``,
    ``distortion_coefficients``) and ``extrinsic/extr_<cam>.xml`` (``rvec``, ``tvec``).
    Wildtrack's extrinsics are in centimetres; ``unit_m`` converts them to metres."""
    root = Path(root)
    intr = sorted((root / "intrinsic_zero").glob("intr_*.xml"))
    if not intr:
        raise CalibrationError(f"{root}: no intrinsic_zero/intr_*.xml files")
    cams = []
    for ip in intr:
        cam = ip.stem[len("intr_"):]
        ep = root / "extrinsic" / f"extr_{cam}.xml"
        if not ep.is_file():
            raise CalibrationError(f"{ep}: extrinsic file for camera {cam!r} not found")
        K = _xml_numbers(ip, "camera_matrix").reshape(3, 3)
        dist = _xml_numbers(ip, "distortion_coefficients")
        rvec = _xml_numbers(ep, "rvec")
        tvec = _xml_numbers(ep, "tvec") * unit_m
        cams.append(Camera(cam, K, dist, rvec, tvec, *image_size))
    return cams


def load_voxelpose_json(path: str | Path, image_size, unit_m: float = 0.001) -> list[Camera]:
    """Import VoxelPose's Campus/Shelf JSON: per camera ``R``, ``T`` (camera centre in world,
    millimetres), ``fx fy cx cy``, ``k`` (3 radial), ``p`` (2 tangential); x_cam = R (X - T)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise CalibrationError(f"{path}: cannot read JSON calibration ({exc})") from None
    cams = []
    for key in sorted(data, key=lambda k: (len(k), k)):
        c = data[key]
        try:
            R = np.array(c["R"], dtype=np.float64)
            centre = np.array(c["T"], dtype=np.float64).ravel() * unit_m
            K = np.array([[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1]], dtype=np.float64)
            k = np.array(c["k"], dtype=np.float64).ravel()
            p = np.array(c["p"], dtype=np.float64).ravel()
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"{path}: camera {key!r}: missing or malformed field ({exc})") from None
        dist = [k[0], k[1], p[0], p[1], k[2]]
        cams.append(Camera(f"cam{key}", K, dist, R, -R @ centre, *image_size))
    return cams
