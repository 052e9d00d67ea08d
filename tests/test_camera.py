import json

import cv2
import numpy as np
import pytest

from camera_helpers import random_camera, random_points
from mhtrack.camera import (Camera, CalibrationError, load_calibration, load_calibration_dir,
                            load_voxelpose_json, load_wildtrack, save_calibration)


@pytest.mark.parametrize("n_dist", [0, 4, 5, 8, 12])
def test_project_matches_cv2_projectPoints(rng, n_dist):
    for _ in range(5):
        cam = random_camera(rng, n_dist=n_dist)
        pts = random_points(rng, 500)
        px, front = cam.project(pts)
        ref, _ = cv2.projectPoints(pts[front], cam.rvec, cam.t, cam.K,
                                   cam.dist[:n_dist] if n_dist else None)
        np.testing.assert_allclose(px[front], ref.reshape(-1, 2), rtol=1e-9, atol=1e-7)
        assert np.all(np.isnan(px[~front]))


def test_points_behind_camera_are_flagged(rng):
    cam = random_camera(rng)
    forward = cam.R[2]
    behind = cam.centre - forward * rng.uniform(0.1, 5, (50, 1))
    ahead = cam.centre + forward * rng.uniform(0.1, 5, (50, 1))
    _, f_behind = cam.project(behind)
    px, f_ahead = cam.project(ahead)
    assert not f_behind.any() and f_ahead.all()
    # points on the optical axis land on the principal point
    np.testing.assert_allclose(px, np.tile(cam.K[:2, 2], (50, 1)), atol=1e-6)


def test_project_keeps_leading_shape(rng):
    cam = random_camera(rng)
    pts = random_points(rng, 24).reshape(2, 3, 4, 3)
    px, front = cam.project(pts)
    assert px.shape == (2, 3, 4, 2) and front.shape == (2, 3, 4)


def test_centre_and_to_camera(rng):
    cam = random_camera(rng)
    np.testing.assert_allclose(cam.to_camera(cam.centre), 0, atol=1e-9)


@pytest.mark.parametrize("n_dist", [0, 5, 8])
def test_floor_back_projection_inverts_projection(rng, n_dist):
    cam = random_camera(rng, n_dist=n_dist)
    floor = np.column_stack([rng.uniform(0, 6, 300), rng.uniform(0, 6, 300), np.zeros(300)])
    px, front = cam.project(floor)
    visible = front & cam.in_image(px)
    assert visible.sum() > 20
    back, hit = cam.pixel_to_plane(px[visible])
    assert hit.all()
    np.testing.assert_allclose(back, floor[visible], atol=1e-6)
    # and at another height
    raised = floor[visible] + [0, 0, 1.1]
    px2, _ = cam.project(raised)
    back2, _ = cam.pixel_to_plane(px2, z=1.1)
    np.testing.assert_allclose(back2, raised, atol=1e-6)


def test_rays_are_unit_and_point_through_pixels(rng):
    cam = random_camera(rng, n_dist=5)
    pts = cam.centre + cam.R[2] * 3 + rng.uniform(-1, 1, (40, 3))
    px, front = cam.project(pts)
    rays = cam.pixel_rays(px)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1, atol=1e-12)
    expected = pts - cam.centre
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    np.testing.assert_allclose(rays, expected, atol=1e-7)


def test_ray_pointing_up_misses_floor(rng):
    cam = Camera.look_at("c", [1, 1, 2.5], [3, 3, 3.0], (640, 480), 70)  # looking slightly up
    _, hit = cam.pixel_to_plane(np.array([[320.0, 0.0]]))
    assert not hit[0]


def test_look_at_conventions():
    cam = Camera.look_at("c", [0.1, 0.1, 2.9], [3, 3, 0.9], (752, 480), 80.0)
    f = 376 / np.tan(np.radians(40))
    np.testing.assert_allclose(cam.K, [[f, 0, 376], [0, f, 240], [0, 0, 1]])
    px, _ = cam.project(np.array([[3, 3, 0.9], [3, 3, 1.9]]))
    np.testing.assert_allclose(px[0], [376, 240], atol=1e-9)
    assert px[1, 1] < px[0, 1]  # higher in the world is higher (smaller v) in the image
    np.testing.assert_allclose(cam.centre, [0.1, 0.1, 2.9], atol=1e-12)
    down = Camera.look_at("d", [3, 3, 3], [3, 3, 0], (640, 480), 90)
    px, front = down.project(np.array([[3.0, 3.0, 0.0]]))
    assert front[0] and np.allclose(px, [[320, 240]])


@pytest.mark.parametrize("suffix", [".yml", ".xml"])
def test_filestorage_round_trip(tmp_path, rng, suffix):
    cam = random_camera(rng, n_dist=8)
    path = tmp_path / f"cam3{suffix}"
    save_calibration(cam, path)
    back = load_calibration(path)
    assert back.name == "cam3" and (back.width, back.height) == (cam.width, cam.height)
    for key in ("K", "dist", "R", "t"):
        np.testing.assert_allclose(getattr(back, key), getattr(cam, key), atol=1e-12)


def test_loads_opencv_calibration_with_rvec_only(tmp_path, rng):
    """A file as OpenCV's calibration sample writes it: distortion_coefficients and rvec."""
    cam = random_camera(rng, n_dist=5)
    path = tmp_path / "left.yaml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", cam.width)
    fs.write("image_height", cam.height)
    fs.write("camera_matrix", cam.K)
    fs.write("distortion_coefficients", cam.dist[:5].reshape(5, 1))
    fs.write("rvec", cam.rvec)
    fs.write("tvec", cam.t)
    fs.release()
    back = load_calibration(path)
    np.testing.assert_allclose(back.R, cam.R, atol=1e-12)
    pts = random_points(rng, 50)
    np.testing.assert_allclose(back.project(pts)[0], cam.project(pts)[0], atol=1e-7, equal_nan=True)


def test_calibration_errors_name_file_and_key(tmp_path):
    path = tmp_path / "c.yml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", np.eye(3))
    fs.release()
    with pytest.raises(CalibrationError, match=r"c\.yml: missing rvec or R, tvec, image_width, image_height"):
        load_calibration(path)
    (tmp_path / "garbage.yml").write_text("not: [a, calibration")
    with pytest.raises(CalibrationError, match="garbage.yml"):
        load_calibration(tmp_path / "garbage.yml")
    with pytest.raises(CalibrationError, match="not found"):
        load_calibration(tmp_path / "absent.yml")
    with pytest.raises(CalibrationError, match="no .yml"):
        load_calibration_dir(tmp_path / "..")


def test_invalid_cameras_rejected():
    K = np.array([[500, 0, 320], [0, 500, 240], [0, 0, 1.0]])
    with pytest.raises(CalibrationError, match="rotation"):
        Camera("c", K, None, np.ones((3, 3)), np.zeros(3), 640, 480)
    with pytest.raises(CalibrationError, match="6 coefficients|0, 4, 5, 8 or 12"):
        Camera("c", K, np.zeros(6), np.eye(3), np.zeros(3), 640, 480)
    with pytest.raises(CalibrationError, match="skew"):
        Camera("c", K + [[0, 3, 0], [0, 0, 0], [0, 0, 0]], None, np.eye(3), np.zeros(3), 640, 480)
    with pytest.raises(CalibrationError, match="image size"):
        Camera("c", K, None, np.eye(3), np.zeros(3), 0, 480)
    # finite, but infinite in the float32 numbers of the kernels
    for K_, t in ((K * [[1e300], [1e300], [1]], np.zeros(3)), (K, [0, 0, 1e300])):
        with pytest.raises(CalibrationError, match="beyond ±3.4e38, the range of the float32"):
            Camera("c", K_, None, np.eye(3), t, 640, 480)


def test_calibration_dir_sorted(tmp_path, rng):
    for name in ("cam1", "cam0", "cam2"):
        save_calibration(random_camera(rng), tmp_path / f"{name}.yml")
    assert [c.name for c in load_calibration_dir(tmp_path)] == ["cam0", "cam1", "cam2"]


def _write_wildtrack(root, cams):
    (root / "intrinsic_zero").mkdir(parents=True)
    (root / "extrinsic").mkdir()
    for name, cam in cams.items():
        fs = cv2.FileStorage(str(root / "intrinsic_zero" / f"intr_{name}.xml"), cv2.FILE_STORAGE_WRITE)
        fs.write("camera_matrix", cam.K)
        fs.write("distortion_coefficients", cam.dist[:5].reshape(1, 5))
        fs.release()
        r = " ".join(f"{v:.17g}" for v in cam.rvec)
        t = " ".join(f"{v * 100:.17g}" for v in cam.t)  # centimetres, as Wildtrack stores them
        (root / "extrinsic" / f"extr_{name}.xml").write_text(
            f'<?xml version="1.0"?>\n<opencv_storage>\n<rvec>{r}</rvec>\n<tvec>{t}</tvec>\n</opencv_storage>\n')


def test_wildtrack_layout(tmp_path, rng):
    cams = {f"CVLab{i}": random_camera(rng, width=1920, height=1080) for i in (1, 2)}
    _write_wildtrack(tmp_path, cams)
    loaded = load_wildtrack(tmp_path)
    assert [c.name for c in loaded] == ["CVLab1", "CVLab2"]
    pts = random_points(rng, 100)
    for c in loaded:
        np.testing.assert_allclose(c.project(pts)[0], cams[c.name].project(pts)[0], atol=1e-6, equal_nan=True)
    (tmp_path / "extrinsic" / "extr_CVLab2.xml").unlink()
    with pytest.raises(CalibrationError, match="extr_CVLab2.xml"):
        load_wildtrack(tmp_path)


@pytest.mark.parametrize("name,size,n", [("campus", (360, 288), 3), ("shelf", (1032, 776), 5)])
def test_voxelpose_campus_shelf_calibrations(shared_data, name, size, n):
    path = shared_data / "campus_shelf_calibration" / f"calibration_{name}.json"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    cams = load_voxelpose_json(path, size)
    raw = json.loads(path.read_text())
    assert len(cams) == n
    rng = np.random.default_rng(3)
    for cam, key in zip(cams, sorted(raw)):
        c = raw[key]
        # the stored R is orthonormal to about 1e-6 only, hence the micrometre tolerance
        np.testing.assert_allclose(cam.centre, np.ravel(c["T"]) / 1000, atol=1e-5)
        # VoxelPose's own convention, written out independently: x = R (X - T) in mm, then distortion
        X = cam.centre + cam.R[2] * rng.uniform(2, 8, (30, 1)) + rng.uniform(-1, 1, (30, 3))
        xc = (np.asarray(c["R"]) @ (X * 1000 - np.ravel(c["T"])).T).T
        x, y = xc[:, 0] / xc[:, 2], xc[:, 1] / xc[:, 2]
        k, p = np.ravel(c["k"]), np.ravel(c["p"])
        r2 = x * x + y * y
        radial = 1 + k[0] * r2 + k[1] * r2 ** 2 + k[2] * r2 ** 3
        xd = x * radial + 2 * p[0] * x * y + p[1] * (r2 + 2 * x * x)
        yd = y * radial + p[0] * (r2 + 2 * y * y) + 2 * p[1] * x * y
        ref = np.column_stack([c["fx"] * xd + c["cx"], c["fy"] * yd + c["cy"]])
        np.testing.assert_allclose(cam.project(X)[0], ref, atol=1e-6)
