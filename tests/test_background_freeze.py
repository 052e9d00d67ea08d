"""End to end: a person who walks in and stands still stays foreground and tracked while the
background model is frozen under the tracked targets, and is absorbed into the background when
it is not (background.freeze_under_targets)."""

import numpy as np
import pytest

from mhtrack.config import from_dict
from mhtrack.evaluation import read_positions

pytestmark = [pytest.mark.slow, pytest.mark.render]

EMPTY, STOP, FRAMES = 15, 30, 100  # the empty room, walking until STOP, then standing still
LEARNING_RATE = 0.01  # 5x the default, so that a standing person is absorbed in about 10 frames


@pytest.fixture(scope="module")
def standing_person(tmp_path_factory):
    from mhtrack.simulator.scenario import from_dict as scenario_from_dict
    from mhtrack.simulator.writer import simulate
    cams = [{"name": f"cam{i}", "resolution": [160, 104], "position": p, "look_at": [3.0, 3.0, 0.8],
             "hfov_deg": 80.0}
            for i, p in enumerate([[0.1, 0.1, 2.9], [5.9, 0.1, 2.9], [5.9, 5.9, 2.9], [0.1, 5.9, 2.9]])]
    scene = {"scenario": {"name": "standing", "frames": FRAMES, "fps": 25, "seed": 5, "noise_gain": 1.0},
             "room": {"size": [6.0, 6.0, 3.0], "tracking_area": [0.5, 0.5, 5.5, 5.5]}, "camera": cams,
             "light": [{"position": [3.0, 3.0, 2.95], "schedule": [[0, 1.0]]}],
             "target": [{"id": 1, "shirt": [200, 40, 40], "trousers": [40, 40, 140], "height": 1.75,
                         "path": [[EMPTY, 2.2, 2.4], [STOP, 2.8, 2.8], [FRAMES - 1, 2.8, 2.8]]}]}
    return simulate(scenario_from_dict(scene), tmp_path_factory.mktemp("freeze") / "sim", progress=False)


def track_and_measure(sim, freeze: bool) -> dict[int, tuple[float, float]]:
    """Per frame after the person appears: the foreground share of the true box's regions
    (mean over the views that see it) and the distance from the truth to the nearest track (m)."""
    from mhtrack.pipeline import TrackerEngine
    from mhtrack.sources import FolderSource
    cfg = from_dict({"flow": {"enabled": False}, "lighting": {"enabled": False},
                     "background": {"learning_rate": LEARNING_RATE, "freeze_under_targets": freeze},
                     "tracker": {"particle_budget": 400}})
    engine = TrackerEngine(FolderSource(sim), cfg)
    gt = read_positions(sim / "gt.csv")
    out = {}
    while (snap := engine.step()) is not None:
        truth = gt[gt[:, 0] == snap.frame, 2:5]
        if len(truth) == 0:
            continue
        mask = engine.processor.bgsub.read_mask()
        boxes = engine.processor.hypotheses.projector.project(truth, None, 0.0).read(engine.device.queue)
        fill = [np.mean(mask[m, y0:y1, x0:x1] == 255)
                for m, (x0, y0, x1, y1) in enumerate(boxes["regions"][0]) if boxes["flags"][0, m] == 0]
        dist = min((np.hypot(t.position[0] - truth[0, 0], t.position[1] - truth[0, 1]) for t in snap.targets),
                   default=np.inf)
        out[snap.frame] = (float(np.mean(fill)), float(dist))
    return out


def test_a_standing_person_stays_foreground_and_tracked_only_with_the_freeze(standing_person):
    frozen = track_and_measure(standing_person, freeze=True)
    learning = track_and_measure(standing_person, freeze=False)
    assert len(frozen) == FRAMES - EMPTY
    walking = frozen[EMPTY + 5][0]
    assert walking > 0.4 and learning[EMPTY + 5][0] == pytest.approx(walking, abs=0.05)
    standing = range(STOP + 10, FRAMES)  # 2.4 s still
    for f in standing:
        fill, dist = frozen[f]
        assert fill > 0.9 * walking and dist < 0.2, (f, fill, dist)
    # without the freeze the same person fades into the background within the same time
    assert all(learning[f][0] < 0.1 * walking for f in standing[-30:]), [learning[f] for f in standing]
