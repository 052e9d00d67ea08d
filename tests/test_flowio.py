import numpy as np
import pytest

from mhtrack.flowio import (FlowFileError, endpoint_error, flow_to_colour, known_mask, read_flo,
                            write_flo)


def test_flo_round_trip_and_layout(tmp_path, rng):
    flow = rng.normal(0, 3, (7, 11, 2)).astype(np.float32)
    path = tmp_path / "f.flo"
    write_flo(path, flow)
    raw = path.read_bytes()
    # The Middlebury layout, read independently: magic, width, height, then (u, v) row-major.
    assert np.frombuffer(raw[:4], "<f4")[0] == np.float32(202021.25)
    assert tuple(np.frombuffer(raw[4:12], "<i4")) == (11, 7)
    assert len(raw) == 12 + 7 * 11 * 8
    assert np.array_equal(np.frombuffer(raw[12:], "<f4").reshape(7, 11, 2), flow)
    assert np.array_equal(read_flo(path), flow)


def test_bad_flo_files_name_the_file(tmp_path):
    bad = tmp_path / "bad.flo"
    bad.write_bytes(np.float32(1.0).tobytes() + np.int32([2, 2]).tobytes() + bytes(32))
    with pytest.raises(FlowFileError, match="bad.flo: not a .flo file"):
        read_flo(bad)
    short = tmp_path / "short.flo"
    short.write_bytes(np.float32(202021.25).tobytes() + np.int32([4, 3]).tobytes() + bytes(10))
    with pytest.raises(FlowFileError, match=r"short.flo: 22 bytes, expected 108 for 4 x 3"):
        read_flo(short)
    with pytest.raises(FlowFileError, match="no_such.flo: cannot read"):
        read_flo(tmp_path / "no_such.flo")
    with pytest.raises(FlowFileError, match=r"must be \(H, W, 2\)"):
        write_flo(tmp_path / "x.flo", np.zeros((3, 3)))


def test_endpoint_error_leaves_out_unknown_flow(rng):
    truth = rng.normal(0, 2, (20, 30, 2)).astype(np.float32)
    flow = truth + np.float32([0.3, 0.4])  # end-point error 0.5 everywhere
    truth[:5] = 1e10  # unknown, as Middlebury marks it
    truth[7, 3, 1] = np.nan
    mask = known_mask(truth)
    assert mask.sum() == 15 * 30 - 1
    assert endpoint_error(flow, truth) == pytest.approx(0.5, abs=1e-6)
    with pytest.raises(ValueError, match="no known flow"):
        endpoint_error(flow, np.full_like(truth, 1e10))


def test_colour_coding_follows_the_middlebury_wheel():
    # One vector per direction at full magnitude, plus zero and unknown flow.
    flow = np.array([[[1, 0], [-1, 0], [0, -1], [0, 1], [0, 0], [1e10, 0]]], np.float32)
    rgb = flow_to_colour(flow).astype(int)[0]
    right, left, up, down, zero, unknown = rgb
    assert right[0] == 255 and right[1] < 40  # red
    assert left[0] < 40 and left[1] > 200 and left[2] > 150  # cyan
    assert up[2] == 255 and up[1] < 40  # blue to violet
    assert down[0] == 255 and down[1] > 150 and down[2] < 40  # orange-yellow
    assert tuple(zero) == (255, 255, 255)
    assert tuple(unknown) == (0, 0, 0)
    half = flow_to_colour(flow * 0.5, max_magnitude=1.0).astype(int)[0]
    assert 120 < half[0, 1] < 140  # half magnitude: halfway to white
