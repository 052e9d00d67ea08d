"""The replay with a simulator-style input folder: images, projected boxes, views, frame rate."""

import shutil

import cv2
import numpy as np
import pytest

from mhtrack.client import ClientError
from mhtrack.config import from_dict
from mhtrack.replay import ReplayEngine
from mhtrack.snapshot import SourceError
from server_helpers import FakeEngine, client, fake_position, make_scene, record_fake, running

pytestmark = pytest.mark.server

FPS = 20.0
BOX = (0.2, 0.3, 1.8)


def _reference_box(cam, position):
    """The box's bounds with OpenCV's projectPoints, clipped to the image."""
    x, y = position[0], position[1]
    w, d, h = BOX
    corners = np.array([(a, b, c) for a in (x - w / 2, x + w / 2) for b in (y - d / 2, y + d / 2) for c in (0, h)])
    px, _ = cv2.projectPoints(corners, cam.rvec, cam.t, cam.K, cam.dist[:5])
    px = px.reshape(-1, 2)
    x0, y0 = np.maximum(px.min(axis=0), 0)
    x1, y1 = np.minimum(px.max(axis=0), (cam.width, cam.height))
    return None if x0 >= x1 or y0 >= y1 else (x0, y0, x1, y1)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("replay")
    cams = make_scene(root / "scene", 12, FPS, n_targets=3, size=(96, 72))
    (root / "run").mkdir()
    record_fake(root / "run" / "rec", FakeEngine(n_targets=3, fps=FPS), 12)
    (root / "run" / "rec" / "run.json").unlink()  # the frame rate must come from the scenario
    return root, cams


def test_replay_projects_boxes_and_shows_images(scene):
    root, cams = scene
    engine = ReplayEngine(root / "run" / "rec", root / "scene", from_dict({"tracker": {"box_size": list(BOX)}}))
    assert engine.cameras == ("cam0", "cam1") and engine.fps == FPS
    assert engine.latest_images() == {}
    for frame in range(12):
        snap = engine.step()
        assert snap.frame == frame
        for t in snap.targets:
            assert t.position == pytest.approx(fake_position(t.id, frame, FPS), abs=1e-6)
            for cam in cams:
                ref = _reference_box(cam, t.position)
                if ref is None:
                    assert cam.name not in t.regions
                else:
                    assert t.regions[cam.name] == pytest.approx(ref, abs=1e-6)
            assert t.views == tuple(t.regions)
        images = engine.latest_images()
        for cam in cams:
            expected = cv2.imread(str(root / "scene" / cam.name / f"{frame:06d}.png"))
            assert np.array_equal(images[cam.name], expected)


def test_replay_reads_videos_in_order(scene, tmp_path):
    root, cams = scene
    scene_dir = tmp_path / "scene"
    shutil.copytree(root / "scene" / "calibration", scene_dir / "calibration")
    frames = [cv2.imread(str(root / "scene" / "cam0" / f"{f:06d}.png")) for f in range(12)]
    writer = cv2.VideoWriter(str(scene_dir / "cam0.mkv"), cv2.VideoWriter_fourcc(*"FFV1"), FPS,
                             (frames[0].shape[1], frames[0].shape[0]))
    if not writer.isOpened():
        pytest.skip("this OpenCV build cannot write FFV1 video")
    for f in frames:
        writer.write(f)
    writer.release()
    engine = ReplayEngine(root / "run" / "rec", scene_dir, fps=FPS)
    for f in range(12):
        engine.step()
        got = engine.latest_images()
        assert set(got) == {"cam0"} and np.array_equal(got["cam0"], frames[f])  # FFV1 is lossless
    engine.reset()
    engine.step()
    assert np.array_equal(engine.latest_images()["cam0"], frames[0])
    engine.close()


def test_replay_camera_selection_and_errors(scene):
    root, _ = scene
    cfg = from_dict({"cameras": {"names": ["cam1"]}})
    assert ReplayEngine(root / "run" / "rec", root / "scene", cfg).cameras == ("cam1",)
    with pytest.raises(SourceError, match="no calibration for cam7"):
        ReplayEngine(root / "run" / "rec", root / "scene", from_dict({"cameras": {"names": ["cam7"]}}))
    engine = ReplayEngine(root / "run" / "rec", root / "scene", loop=True)
    frames = [engine.step().frame for _ in range(26)]
    assert frames == list(range(12)) * 2 + [0, 1]


def test_a_replay_refuses_set_param_since_it_applies_none(scene):
    """The replay serves the recorded tracks: no online parameter changes them, so a change is
    refused with invalid_value rather than answered ok and echoed by get_params while ignored."""
    root, _ = scene
    engine = ReplayEngine(root / "run" / "rec")
    before = engine.get_params()
    with running(engine) as st, client(st) as c:
        for key, value in (("tracker.particle_budget", 500), ("detector.enabled", False),
                           ("lighting.enabled", False)):
            with pytest.raises(ClientError) as info:
                c.request("set_param", key=key, value=value)
            assert info.value.code == "invalid_value"
            assert info.value.message == (f"{key}: a replay serves the recorded tracks and applies no parameter; "
                                          "serve the source to track it with other ones")
        assert c.request("get_params") == before
