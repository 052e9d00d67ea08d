"""RUN/top_view.png (mhtrack.apps.track.top_view): the tracks on the floor in metres, with the ground truth."""

import cv2
import numpy as np

from mhtrack.apps.track import GT_GREY, ground_truth_paths, top_view

GREY = round(float(GT_GREY) * 255)


def _grey_per_row(path):
    """Per image row, the number of pixels in the ground truth's grey."""
    img = cv2.imread(str(path)).astype(int)
    return (np.abs(img - GREY) <= 2).all(axis=2).sum(axis=1), img.shape


def test_top_view_draws_the_ground_truth_in_grey(tmp_path):
    xs = np.linspace(1.0, 4.0, 50)
    gt = {1: np.c_[xs, np.full(50, 2.0)]}                                       # a walk along y = 2
    tracks = {3: np.c_[np.full(40, 4.6), np.linspace(0.5, 3.5, 40)], 8: np.c_[xs[:30], np.full(30, 1.0)]}
    top_view(tracks, (0.0, 0.0, 5.0, 4.0), tmp_path / "with.png", gt=gt)
    top_view(tracks, (0.0, 0.0, 5.0, 4.0), tmp_path / "without.png")
    rows, shape = _grey_per_row(tmp_path / "with.png")
    # about 100 px per metre: the 3 m walk is a grey line some 300 px long across the image
    assert rows.max() > 250 and rows.max() > 0.35 * shape[1]
    line_row = int(np.argmax(rows))
    assert 0.3 * shape[0] < line_row < 0.7 * shape[0]  # y = 2 m, the middle of the 0..4 m area
    rows, _ = _grey_per_row(tmp_path / "without.png")
    assert rows.max() < 20  # no ground truth, no grey line (anti-aliasing aside)


def test_top_view_without_an_area_or_tracks_still_writes_a_picture(tmp_path):
    top_view({}, (), tmp_path / "empty.png")
    top_view({4: [(1.0, 1.0)]}, (), tmp_path / "one.png")
    assert cv2.imread(str(tmp_path / "empty.png")) is not None
    assert cv2.imread(str(tmp_path / "one.png")).std() > 5


def test_ground_truth_paths_reads_gt_csv_over_the_frames_tracked(tmp_path):
    assert ground_truth_paths(tmp_path, 10) is None  # no gt.csv: not a simulator folder
    (tmp_path / "gt.csv").write_text("frame,id,x,y,z\n0,7,1.0,2.0,0\n0,9,3.0,1.0,0\n1,7,1.1,2.0,0\n"
                                     "2,7,1.2,2.0,0\n2,9,3.0,1.1,0\n")
    paths = ground_truth_paths(tmp_path, 2)
    assert sorted(paths) == [7, 9]
    np.testing.assert_allclose(paths[7], [[1.0, 2.0], [1.1, 2.0]])
    np.testing.assert_allclose(paths[9], [[3.0, 1.0]])
    (tmp_path / "gt.csv").write_text("frame,id\n")
    assert ground_truth_paths(tmp_path, 2) is None  # unreadable: the run goes on without
