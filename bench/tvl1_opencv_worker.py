"""OpenCV's DualTVL1 as a worker process for ``bench/bench_tvl1.py``.

opencv-contrib (``cv2.optflow``) cannot live in mhtrack's environment beside opencv-python-headless,
so the benchmark runs this file with the interpreter of a separate venv. One JSON request per stdin
line: ``{"frame0": a.npy, "frame1": b.npy, "out": flow.npy, "params": {...}, "threads": 2}``; the
reply line is ``{"ms": time of calc() alone}`` or ``{"error": "..."}``. An empty line ends it.
"""

import json
import sys
import time

import cv2
import numpy as np


def main() -> int:
    for line in sys.stdin:
        if not line.strip():
            break
        req = json.loads(line)
        try:
            cv2.setNumThreads(int(req.get("threads", 2)))
            p = req["params"]
            # Positional: OpenCV 5.1 spells the keyword 'innnerIterations'.
            tvl1 = cv2.optflow.DualTVL1OpticalFlow_create(
                p["tau"], p["lambda_"], p["theta"], p["scales"], p["warps"], p["epsilon"],
                p["inner_iterations"], p["outer_iterations"], p["scale_step"], 0.0, p["median_filter"], False)
            f0, f1 = np.load(req["frame0"]), np.load(req["frame1"])
            t0 = time.perf_counter()
            flow = tvl1.calc(f0, f1, None)
            ms = (time.perf_counter() - t0) * 1e3
            np.save(req["out"], flow)
            reply = {"ms": ms}
        except Exception as exc:  # the benchmark reports it; the worker stays up
            reply = {"error": f"{type(exc).__name__}: {exc}"}
        print(json.dumps(reply), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
