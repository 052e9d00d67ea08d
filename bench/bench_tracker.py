"""The whole tracker, one frame set of 4 cameras at 752x480 per timing: source read, pre-processing,
(flow), integral images, occlusion test, hypotheses of every target, filters, detection.

Cases for 1, 2, 4 and 8 walking people at one global particle budget (the frame cost must not grow
with the number of targets, Eq. 3.7), with colour only, and 4 people with TV-L1 flow on. No CPU
library does this job, so there is no reference ('-'); the figure is the frame time, and
``frames/s`` in the notes, with the process's CPU time per frame set (all its threads: on a machine
shared with other jobs it is less disturbed than the wall time) and the stages' medians. The scenes
are rendered once per run by the simulator into a temporary folder; timing starts once every
person is registered.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from bench.harness import Case
from mhtrack.config import from_dict

FRAMES = 70
ENTER = 5          # the room is empty for the first frames, for the background model
WARM = 30          # frames stepped before timing: every person registered
_scenes: dict[int, Path] = {}
_tmp = tempfile.TemporaryDirectory(prefix="mhtrack-bench-tracker-")


def _scenario(n: int) -> dict:
    rng = np.random.default_rng(n)
    cams = [{"name": f"cam{i}", "resolution": [752, 480], "position": p, "look_at": [3.0, 3.0, 0.9], "hfov_deg": 80.0}
            for i, p in enumerate([[0.1, 0.1, 2.9], [5.9, 0.1, 2.9], [5.9, 5.9, 2.9], [0.1, 5.9, 2.9]])]
    targets = []
    for k in range(n):
        # people on a ring, each walking a short arc, 0.9-1.2 m apart on an 8-person ring
        a0 = 2 * np.pi * k / max(n, 1) + 0.3
        arc = np.linspace(a0, a0 + 0.6, 4)
        keys = [[ENTER + int(i * (FRAMES - ENTER - 1) / 3), 3.0 + 1.6 * np.cos(a), 3.0 + 1.6 * np.sin(a)]
                for i, a in enumerate(arc)]
        shirt = [int(v) for v in rng.integers(30, 230, 3)]
        targets.append({"id": k + 1, "shirt": shirt, "trousers": [int(v) for v in rng.integers(20, 120, 3)],
                        "height": float(rng.uniform(1.6, 1.9)), "path": [[int(f), float(x), float(y)] for f, x, y in keys]})
    return {"scenario": {"name": f"bench_{n}", "frames": FRAMES, "fps": 25, "seed": n, "noise_gain": 1.0},
            "room": {"size": [6.0, 6.0, 3.0], "tracking_area": [0.5, 0.5, 5.5, 5.5]},
            "camera": cams, "light": [{"position": [3.0, 3.0, 2.95], "schedule": [[0, 1.0]]}], "target": targets}


def _scene(n: int) -> Path:
    if n not in _scenes:
        from mhtrack.simulator.scenario import from_dict as scenario_from_dict
        from mhtrack.simulator.writer import simulate
        _scenes[n] = simulate(scenario_from_dict(_scenario(n)), Path(_tmp.name) / f"n{n}", progress=False)
    return _scenes[n]


def _case(device, n: int, flow: bool) -> Case:
    from mhtrack.pipeline import TrackerEngine
    from mhtrack.sources import FolderSource
    cfg = from_dict({"flow": {"enabled": flow}})

    def setup(rng):
        engine = TrackerEngine(FolderSource(_scene(n)), cfg, device=device)
        for _ in range(WARM):
            engine.step()
        return {"engine": engine, "targets": [], "ms": [], "cpu_ms": []}

    def ours(st):
        cpu = time.process_time()
        snap = st["engine"].step()
        if snap is None:  # the sequence ended: start again from the first timed frame
            st.update(setup(None))
            cpu = time.process_time()
            snap = st["engine"].step()
        st["cpu_ms"].append(1e3 * (time.process_time() - cpu))
        st["targets"].append(len(snap.targets))
        st["ms"].append(snap.timings_ms)

    def notes(st):
        out = {"targets tracked": float(np.median(st["targets"])) if st["targets"] else 0.0}
        if st["cpu_ms"]:
            out["cpu ms"] = float(np.median(st["cpu_ms"]))
        for stage in ("preprocess", "flow", "tracker", "update", "detection"):
            vals = [t[stage] for t in st["ms"] if stage in t]
            if vals:
                out[f"{stage} ms"] = float(np.median(vals))
        return out

    name = f"tracker, {n} target{'s' if n > 1 else ''}, {'colour + TV-L1 flow' if flow else 'colour only'}"
    # bytes: the 4 frames read once, the background model read and written (K = 5 modes of 5 floats)
    pixels = 4 * 752 * 480
    return Case(name, "4x752x480", setup, ours, None, "-", pixels * (3 + 2 * 5 * 5 * 4), repeats=20, warmup=2,
                extra=notes)


def register(suite) -> None:
    for n in (1, 2, 4, 8):
        suite.add(_case(suite.device, n, flow=False))
    suite.add(_case(suite.device, 4, flow=True))
