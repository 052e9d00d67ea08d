import numpy as np

from mhtrack.robustness.background_update import BackgroundUpdate, region_mask


def test_region_mask_is_the_union_of_rectangles():
    m = region_mask(np.array([[1, 2, 4, 5], [3, 0, 6, 2], [-3, -3, 1, 1]]), 6, 7)
    ref = np.zeros((6, 7), bool)
    ref[2:5, 1:4] = True
    ref[0:2, 3:6] = True
    ref[0:1, 0:1] = True
    np.testing.assert_array_equal(m, ref)


def test_update_covers_the_image_as_targets_move(rng):
    """Eq. 4.2-4.6 against a direct set computation: every pixel is re-initialised exactly once,
    never while a target covers it, and the update ends when all are done."""
    h, w = 37, 53
    bmu = BackgroundUpdate(2, h, w)
    track = [np.array([[x, 10, x + 9, 30]]) for x in range(5, 45, 3)]  # one target walks right
    first = bmu.start([1], [np.zeros((0, 4), int), track[0]])
    assert not first[0].any()                                    # camera 0 is not updating
    count = (first[1] > 0).astype(int)
    np.testing.assert_array_equal(first[1] > 0, ~region_mask(track[0], h, w))
    finished_at = None
    for t in range(1, len(track) + 1):
        regions = track[t] if t < len(track) else np.zeros((0, 4), int)  # then it leaves the view
        mask, finished = bmu.step([np.zeros((0, 4), int), regions])
        if mask is not None:
            assert not (mask[1] > 0)[region_mask(regions, h, w)].any()
            count += mask[1] > 0
        if finished:
            finished_at = t
            break
    # the box is 9 px wide and moves 3 px a frame: its first region is wholly exposed at t = 3
    assert finished == [1] and finished_at == 3 and not bmu.active
    np.testing.assert_array_equal(count, 1)


def test_a_standing_target_keeps_its_pixels_until_it_moves():
    bmu = BackgroundUpdate(1, 20, 20)
    still = [np.array([[5, 5, 10, 15]])]
    bmu.start([0], still)
    for _ in range(5):
        mask, finished = bmu.step(still)
        assert mask is None and finished == []
    assert bmu.active and abs(bmu.coverage()[0] - (1 - 50 / 400)) < 1e-12
