"""``python -m bench.tracker_lockstep [FRAMES]``: the tracker benchmark's scenes of 1, 2, 4 and 8
people stepped in lock-step, one frame of each in turn, so that the load of other jobs on a shared
machine falls alike on every case; prints the median milliseconds per frame set of each stage (the
engine's ``timings_ms``) and of the process's CPU time (all its threads), and by how much the
largest case exceeds the smallest in wall and CPU time."""

from __future__ import annotations

import sys
import time

import numpy as np

from bench.bench_tracker import FRAMES, WARM, _scene
from mhtrack.config import from_dict
from mhtrack.device import Device
from mhtrack.pipeline import TrackerEngine
from mhtrack.sources import FolderSource

PEOPLE = (1, 2, 4, 8)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    frames = min(int(argv[0]) if argv else FRAMES - WARM, FRAMES - WARM)
    device = Device()
    cfg = from_dict({"flow": {"enabled": False}})
    engines = {n: TrackerEngine(FolderSource(_scene(n)), cfg, device=device) for n in PEOPLE}
    for engine in engines.values():
        for _ in range(WARM):
            engine.step()
    rows: dict[int, list[dict]] = {n: [] for n in PEOPLE}
    for _ in range(frames):
        for n, engine in engines.items():
            cpu = time.process_time()
            snap = engine.step()
            row = dict(snap.timings_ms)
            row["cpu"] = 1e3 * (time.process_time() - cpu)
            row["targets"] = len(snap.targets)
            rows[n].append(row)
    stages = sorted({k for n in PEOPLE for r in rows[n] for k in r})
    print(f"median over {frames} frame sets".ljust(28) + "".join(f"{n:>4} people" for n in PEOPLE))
    medians = {stage: [float(np.median([r.get(stage, 0.0) for r in rows[n]])) for n in PEOPLE] for stage in stages}
    for stage in stages:
        print(stage.ljust(28) + "".join(f"{v:11.2f}" for v in medians[stage]))
    # the goal (issue 7): the frame cost within 15 % whatever the number of people
    for stage, what in (("total", "wall time"), ("cpu", "CPU time")):
        print(f"{what} per frame set, largest against smallest: {100 * (max(medians[stage]) / min(medians[stage]) - 1):+.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
