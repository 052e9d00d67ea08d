import cv2
import numpy as np
import pytest

from camera_helpers import random_camera
from mhtrack.camera import Camera, save_calibration
from mhtrack.sources import STOPPED_AFTER, FolderSource, SourceError, stack_frames


def _folder(tmp_path, rng, n=6, w=65, h=49, video=False):
    frames = {}
    for name in ("cam0", "cam1"):
        cam = Camera("x", np.array([[60.0, 0, w / 2], [0, 60, h / 2], [0, 0, 1]]), None, np.eye(3), [0, 0, 3], w, h)
        save_calibration(cam, tmp_path / "calibration" / f"{name}.yml")
        frames[name] = rng.integers(0, 256, (n, h, w, 3), dtype=np.uint8)
        if video and name == "cam1":
            vw = cv2.VideoWriter(str(tmp_path / f"{name}.mkv"), cv2.VideoWriter_fourcc(*"FFV1"), 30, (w, h))
            for f in frames[name]:
                vw.write(f)
            vw.release()
        else:
            (tmp_path / name).mkdir()
            for i, f in enumerate(frames[name]):
                cv2.imwrite(str(tmp_path / name / f"{i:06d}.png"), f)
    return frames


def test_reads_image_sequences_and_videos_losslessly(tmp_path, rng):
    frames = _folder(tmp_path, rng, w=64, h=48, video=True)  # FFV1 in OpenCV wants even sizes
    (tmp_path / "scenario.toml").write_text("[scenario]\nfps = 12.5\n")
    src = FolderSource(tmp_path)
    assert src.camera_names == ["cam0", "cam1"] and len(src) == 6 and src.fps == 12.5
    for i, fs in enumerate(src):
        assert fs.complete and not fs.problems
        np.testing.assert_array_equal(fs.images[0], frames["cam0"][i])
        np.testing.assert_array_equal(fs.images[1], frames["cam1"][i])  # FFV1 is lossless


def test_missing_and_corrupt_frames_are_reported_not_fatal(tmp_path, rng):
    frames = _folder(tmp_path, rng, n=12)
    (tmp_path / "cam1" / "000002.png").unlink()
    (tmp_path / "cam0" / "000003.png").write_bytes(b"\x89PNG garbage")
    src = FolderSource(tmp_path)
    fs = src.read(2)
    assert fs.images[1] is None and "camera cam1: frame 2 missing" in fs.problems[0]
    np.testing.assert_array_equal(fs.images[0], frames["cam0"][2])
    assert "000003.png unreadable" in src.read(3).problems[0]
    stacked, ok = stack_frames(src.read(2), src.cameras)
    assert stacked.shape == (2, 49, 65, 3) and list(ok) == [True, False] and not stacked[1].any()
    for i in range(5, 12):
        (tmp_path / "cam1" / f"{i:06d}.png").unlink()
    assert not src.read(4).problems
    problems = [src.read(i).problems for i in range(5, 12)]
    stopped = [i for i, p in zip(range(5, 12), problems) if p and "camera stopped" in p[0]]
    assert stopped == [5 + STOPPED_AFTER - 1]


def test_clear_errors(tmp_path, rng):
    with pytest.raises(SourceError, match="source folder not found"):
        FolderSource(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(SourceError, match="calibration folder not found"):
        FolderSource(tmp_path / "empty")
    _folder(tmp_path, rng)
    with pytest.raises(SourceError, match="no calibration for camera.*cam7"):
        FolderSource(tmp_path, camera_names=["cam7"])
    save_calibration(random_camera(rng, width=80, height=60), tmp_path / "calibration" / "cam0.yml")
    with pytest.raises(SourceError, match="cam0 delivers 65x49 images but is calibrated for 80x60"):
        FolderSource(tmp_path)


def test_a_calibrated_camera_without_frames_stops_the_source_naming_it(tmp_path, rng):
    """Leaving it out without a word would leave the rig a view short (its video named other than
    its calibration, say); naming the cameras to use leaves it out on purpose."""
    _folder(tmp_path, rng)
    (tmp_path / "masks").mkdir()  # other folders (the simulator's masks) are not cameras
    assert FolderSource(tmp_path).camera_names == ["cam0", "cam1"]
    save_calibration(random_camera(rng), tmp_path / "calibration" / "cam9.yml")
    with pytest.raises(SourceError, match=r"no frames for calibrated camera 'cam9' .*\(\[cameras\] names\)"):
        FolderSource(tmp_path)
    assert FolderSource(tmp_path, camera_names=["cam0", "cam1"]).camera_names == ["cam0", "cam1"]
    with pytest.raises(SourceError, match="no frames for calibrated camera 'cam9'"):
        FolderSource(tmp_path, camera_names=["cam0", "cam9"])


def test_cameras_of_different_sizes_are_processed_at_one_size(tmp_path, rng):
    """Each view is resized to the smallest width and height, its calibration with it: a floor
    point projects where the resized image shows it (u' = (u + 0.5) * sx - 0.5)."""
    sizes = {"cam0": (80, 60), "cam1": (120, 70)}
    native = {}
    for name, (w, h) in sizes.items():
        cam = Camera.look_at(name, (0.2, 0.3, 2.8), (2.0, 2.0, 0.5), (w, h), 80.0)
        native[name] = cam
        save_calibration(cam, tmp_path / "calibration" / f"{name}.yml")
        (tmp_path / name).mkdir()
        for i in range(2):
            cv2.imwrite(str(tmp_path / name / f"{i:06d}.png"), rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
    src = FolderSource(tmp_path)
    assert [(c.width, c.height) for c in src.cameras] == [(80, 60), (80, 60)]
    assert len(src.notes) == 1 and "80x60" in src.notes[0] and "cam1 from 120x70" in src.notes[0]
    fs = src.read(1)
    assert fs.complete and all(img.shape == (60, 80, 3) for img in fs.images)
    expected = cv2.resize(cv2.imread(str(tmp_path / "cam1" / "000001.png")), (80, 60), interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(fs.images[1], expected)
    points = rng.uniform([0.5, 0.5, 0.0], [3.5, 3.5, 1.8], (20, 3))
    u_native, front = native["cam1"].project(points)
    u_resampled, front2 = src.cameras[1].project(points)
    scale = np.array([80 / 120, 60 / 70])
    np.testing.assert_allclose(u_resampled, (u_native + 0.5) * scale - 0.5, atol=1e-9)
    assert np.array_equal(front, front2)


def test_jpegs_cut_short_or_corrupt_are_left_out_with_a_problem(tmp_path, rng, capfd):
    """OpenCV decodes a damaged JPEG as far as it can, saying so only on stderr: such a frame is
    left out with a problem for its camera, its neighbours decode as they are."""
    frames = _folder(tmp_path, rng, n=4)
    for name in ("cam0", "cam1"):
        for i, f in enumerate(frames[name]):
            (tmp_path / name / f"{i:06d}.png").unlink()
            (tmp_path / name / f"{i:06d}.jpg").write_bytes(cv2.imencode(".jpg", f)[1].tobytes())
    cut = tmp_path / "cam0" / "000001.jpg"
    cut.write_bytes(cut.read_bytes()[:-40])
    flipped = tmp_path / "cam1" / "000002.jpg"
    data = bytearray(flipped.read_bytes())
    scan = data.find(b"\xff\xda")
    middle = (scan + len(data)) // 2
    data[middle:middle + 16] = bytes(b ^ 0xFF for b in data[middle:middle + 16])
    flipped.write_bytes(bytes(data))
    assert cv2.imdecode(np.frombuffer(bytes(data), np.uint8), cv2.IMREAD_COLOR) is not None  # decodes, wrongly
    src = FolderSource(tmp_path)
    capfd.readouterr()
    assert src.read(0).complete and not src.read(0).problems
    fs = src.read(1)
    assert fs.images[0] is None and fs.images[1] is not None
    assert fs.problems == ["camera cam0: 000001.jpg is damaged (decoder: Premature end of JPEG file)"]
    fs = src.read(2)
    assert fs.images[0] is not None and fs.images[1] is None and len(fs.problems) == 1
    assert fs.problems[0].startswith("camera cam1: 000002.jpg is damaged (decoder: Corrupt JPEG data")
    assert "Corrupt JPEG" not in capfd.readouterr().err  # an event now, not a line on stderr


def test_pngs_cut_short_are_left_out_with_a_problem(tmp_path, rng):
    _folder(tmp_path, rng, n=3)
    cut = tmp_path / "cam1" / "000001.png"
    cut.write_bytes(cut.read_bytes()[:-20])
    fs = FolderSource(tmp_path).read(1)
    assert fs.images[0] is not None and fs.images[1] is None
    assert fs.problems == ["camera cam1: 000001.png unreadable"]
