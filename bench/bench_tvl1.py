"""TV-L1 optical flow: ours (kernels/tvl1.cl) against OpenCV's DualTVL1 on the Middlebury pairs.

OpenCV's TV-L1 is in opencv-contrib (``cv2.optflow``), which cannot be installed beside mhtrack's
opencv-python-headless, so it runs in a worker process (``bench/tvl1_opencv_worker.py``) started with
the interpreter of its own venv, in the same benchmark run, on the same frames; the worker times
``calc()`` alone (notes: ``cv_calc_ms``). Create that venv once, in the checkout:

    python3 -m venv .venv-contrib && .venv-contrib/bin/pip install opencv-contrib-python-headless numpy

(or point ``MHTRACK_OPENCV_CONTRIB_PYTHON`` at another interpreter with cv2.optflow). Without it
the reference is skipped, with a message saying so.

Cases: the ``opencv`` preset against OpenCV's defaults per pair, at the native size, 752x480 and
376x240 (frames resized with cv2.resize, ground truth resized nearest-neighbour and its vectors
scaled); the ``realtime`` preset on 4 cameras at once (pairs 1-4 and 5-8 as the 4 views) against
OpenCV with the same parameters on the 4 pairs one after another. Notes give EPE (px, over pixels
with known ground truth) of ours and OpenCV's, and our primal-dual iteration count.
``MHTRACK_BENCH_TVL1=opencv`` (or ``realtime``) runs only that preset's cases.
"""

from __future__ import annotations

import atexit
import json
import os
import statistics
import subprocess
import sys
import tempfile
from dataclasses import asdict
from pathlib import Path

import numpy as np

from bench.harness import Case

REPO = Path(__file__).resolve().parents[1]
PAIRS = ("RubberWhale", "Grove2", "Dimetrodon", "Hydrangea", "Venus", "Grove3", "Urban3", "Urban2")
SIZES = (None, (752, 480), (376, 240))  # None: the pair's own size
VENV_HINT = ("python3 -m venv .venv-contrib && .venv-contrib/bin/pip install "
             "opencv-contrib-python-headless numpy")


def _data_dir() -> Path:
    return Path(os.environ.get("MHTRACK_SHARED_DATA", REPO.parent / "shared" / "data")) / "middlebury_flow_other"


def load_pair(seq: str, size: tuple[int, int] | None):
    """Grey frames (H, W) uint8 and ground truth (H, W, 2) of a pair, resized to ``size`` (W, H)."""
    import cv2
    from mhtrack.flowio import known_mask, read_flo
    root = _data_dir() / seq
    f0 = cv2.cvtColor(cv2.imread(str(root / "frame10.png")), cv2.COLOR_BGR2GRAY)
    f1 = cv2.cvtColor(cv2.imread(str(root / "frame11.png")), cv2.COLOR_BGR2GRAY)
    gt = read_flo(root / "flow10.flo")
    if size is not None and size != (f0.shape[1], f0.shape[0]):
        w, h = size
        interp = cv2.INTER_AREA if w < f0.shape[1] else cv2.INTER_LINEAR
        sx, sy = w / f0.shape[1], h / f0.shape[0]
        f0 = cv2.resize(f0, (w, h), interpolation=interp)
        f1 = cv2.resize(f1, (w, h), interpolation=interp)
        gt = cv2.resize(gt, (w, h), interpolation=cv2.INTER_NEAREST)
        unknown = ~known_mask(gt)  # before scaling: scaled markers could fall under the 1e9 threshold
        gt *= np.float32([sx, sy])
        gt[unknown] = np.nan
    return f0, f1, gt


class OpenCVWorker:
    """The OpenCV DualTVL1 worker process (lazily started, stopped at exit)."""

    def __init__(self, python: Path):
        self.python = python
        self.proc = None
        self.tmp = tempfile.TemporaryDirectory(prefix="mhtrack-tvl1-")
        self.count = 0

    def calc(self, f0: np.ndarray, f1: np.ndarray, params: dict, threads: int = 2):
        """OpenCV's flow (H, W, 2) and the time of calc() inside the worker (ms)."""
        if self.proc is None:
            self.proc = subprocess.Popen([str(self.python), str(REPO / "bench" / "tvl1_opencv_worker.py")],
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            atexit.register(self.close)
        self.count += 1
        tmp = Path(self.tmp.name)
        a, b, out = tmp / f"a{self.count}.npy", tmp / f"b{self.count}.npy", tmp / f"o{self.count}.npy"
        np.save(a, f0)
        np.save(b, f1)
        request = {"frame0": str(a), "frame1": str(b), "out": str(out), "params": params, "threads": threads}
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the OpenCV worker ({self.python}) exited without an answer")
        reply = json.loads(line)
        if "error" in reply:
            raise RuntimeError(f"OpenCV worker: {reply['error']}")
        flow = np.load(out)
        for p in (a, b, out):
            p.unlink()
        return flow, reply["ms"]

    def close(self):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.stdin.write("\n")
            self.proc.stdin.flush()
            self.proc.wait(timeout=30)


def _contrib_python() -> Path | None:
    python = Path(os.environ.get("MHTRACK_OPENCV_CONTRIB_PYTHON", REPO / ".venv-contrib" / "bin" / "python"))
    if not python.exists():
        print(f"bench_tvl1: OpenCV reference skipped: no interpreter at {python}; create the venv with\n"
              f"    {VENV_HINT}\n(or set MHTRACK_OPENCV_CONTRIB_PYTHON)", file=sys.stderr)
        return None
    check = subprocess.run([str(python), "-c", "import cv2; cv2.optflow.DualTVL1OpticalFlow_create"],
                           capture_output=True, text=True)
    if check.returncode != 0:
        print(f"bench_tvl1: OpenCV reference skipped: {python} has no cv2.optflow "
              f"({check.stderr.strip().splitlines()[-1] if check.stderr.strip() else 'import failed'}); "
              f"install it with\n    {VENV_HINT}", file=sys.stderr)
        return None
    return python


def register(suite) -> None:
    from mhtrack.flowio import endpoint_error
    from mhtrack.ops.tvl1 import PRESETS, TVL1Flow

    if not _data_dir().is_dir():
        print(f"bench_tvl1: skipped: Middlebury pairs not found at {_data_dir()}", file=sys.stderr)
        return
    python = _contrib_python()
    worker = OpenCVWorker(python) if python is not None else None
    threads = int(os.environ.get("OMP_NUM_THREADS", "2"))
    ref_name = f"OpenCV DualTVL1 ({threads} thr)" if worker else "-"

    def opencv_case(seq, size):
        f0, f1, gt = load_pair(seq, size)
        h, w = f0.shape
        flow = TVL1Flow(suite.device, 1, h, w, PRESETS["opencv"])
        state = {"ours": None, "ref": None, "cv_ms": []}

        def ours(st):
            st["ours"] = flow.compute_pair(f0[None], f1[None])[0]

        def reference(st):
            st["ref"], ms = worker.calc(f0, f1, asdict(PRESETS["opencv"]), threads)
            st["cv_ms"].append(ms)

        def extra(st):
            out = {"epe": round(endpoint_error(st["ours"], gt), 4), "iterations": int(flow.iterations()[0])}
            if st["ref"] is not None:
                out["epe_opencv"] = round(endpoint_error(st["ref"], gt), 4)
                out["cv_calc_ms"] = round(statistics.median(st["cv_ms"]), 1)
            return out

        suite.add(Case(name=f"tvl1 opencv {seq}", size=f"{w}x{h}", setup=lambda rng: state, ours=ours,
                       reference=reference if worker else None, reference_name=ref_name,
                       bytes_moved=w * h * (2 + 8), repeats=2, warmup=1, extra=extra))

    def realtime_case(group, size):
        pairs = [load_pair(seq, size) for seq in group]
        f0 = np.stack([p[0] for p in pairs])
        f1 = np.stack([p[1] for p in pairs])
        m, h, w = f0.shape
        flow = TVL1Flow(suite.device, m, h, w, PRESETS["realtime"])
        state = {"ours": None, "ref": None, "cv_ms": []}

        def ours(st):
            st["ours"] = flow.compute_pair(f0, f1)

        def reference(st):
            results = [worker.calc(a, b, asdict(PRESETS["realtime"]), threads) for a, b in zip(f0, f1)]
            st["ref"] = [r[0] for r in results]
            st["cv_ms"].append(sum(r[1] for r in results))

        def extra(st):
            out = {}
            for k, (seq, p) in enumerate(zip(group, pairs)):
                out[f"epe {seq}"] = round(endpoint_error(st["ours"][k], p[2]), 4)
                if st["ref"] is not None:
                    out[f"epe_opencv {seq}"] = round(endpoint_error(st["ref"][k], p[2]), 4)
            if st["ref"] is not None:
                out["cv_calc_ms"] = round(statistics.median(st["cv_ms"]), 1)
            return out

        suite.add(Case(name=f"tvl1 realtime {m} cams ({', '.join(group)})", size=f"{m}x{w}x{h}",
                       setup=lambda rng: state, ours=ours, reference=reference if worker else None,
                       reference_name=ref_name, bytes_moved=m * w * h * (2 + 8), repeats=5, warmup=1,
                       extra=extra))

    only = os.environ.get("MHTRACK_BENCH_TVL1", "")
    if only not in ("", "opencv", "realtime"):
        raise SystemExit(f"bench_tvl1: MHTRACK_BENCH_TVL1 must be 'opencv' or 'realtime', got {only!r}")
    if only in ("", "opencv"):
        for size in SIZES:
            for seq in PAIRS:
                opencv_case(seq, size)
    if only in ("", "realtime"):
        for size in SIZES[1:]:
            for group in (PAIRS[:4], PAIRS[4:]):
                realtime_case(group, size)
