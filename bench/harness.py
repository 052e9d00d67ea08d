"""The benchmark harness: warm-up, alternating timed runs of ours and the reference on fresh
non-zero inputs, median and spread, the device's measured copy bandwidth, and for each case the
bytes it must move and the fraction of that bandwidth it reached."""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np


@dataclass
class Case:
    """One benchmark case.

    ``setup(rng)`` makes fresh inputs and returns a state object; ``ours(state)`` and
    ``reference(state)`` each run the job once to completion (``ours`` must wait for the device,
    e.g. ``queue.finish()``); ``bytes_moved`` is the memory traffic our kernel cannot avoid
    (inputs read once plus outputs written once).
    """

    name: str
    size: str
    setup: Callable
    ours: Callable
    reference: Callable | None
    reference_name: str
    bytes_moved: int
    repeats: int = 20
    warmup: int = 3
    extra: Callable | None = None  # extra(state) -> dict of accuracy figures etc. for the record
    benchmark: str = ""  # the bench_<name> module that registered it


@dataclass
class Record:
    name: str
    size: str
    device: str
    ours_ms: float
    ours_spread_ms: float
    reference: str
    reference_ms: float | None
    reference_spread_ms: float | None
    speedup: float | None
    bytes: int
    bandwidth_fraction: float | None
    extra: dict = field(default_factory=dict)
    benchmark: str = ""


def _spread(samples: list[float]) -> float:
    """Half the interquartile range, in the samples' unit."""
    q = np.percentile(samples, [25, 75])
    return float(q[1] - q[0]) / 2


def copy_bandwidth_gbs(device, nbytes: int = 64 << 20, repeats: int = 10) -> float:
    """Device-to-device copy bandwidth (read + write bytes per second / 1e9), median of repeats."""
    import pyopencl as cl
    src, dst = device.empty(nbytes), device.empty(nbytes)
    cl.enqueue_fill_buffer(device.queue, src, np.uint8(1), 0, nbytes)
    device.queue.finish()
    times = []
    for _ in range(repeats + 2):
        t0 = time.perf_counter()
        cl.enqueue_copy(device.queue, dst, src, byte_count=nbytes)
        device.queue.finish()
        times.append(time.perf_counter() - t0)
    return 2 * nbytes / statistics.median(times[2:]) / 1e9


class Suite:
    def __init__(self, device, rng_seed: int = 0):
        self.device = device
        self.cases: list[Case] = []
        self.rng = np.random.default_rng(rng_seed)
        self._bandwidth: float | None = None

    def add(self, case: Case) -> None:
        self.cases.append(case)

    @property
    def bandwidth_gbs(self) -> float:
        if self._bandwidth is None:
            self._bandwidth = copy_bandwidth_gbs(self.device)
        return self._bandwidth

    def run_case(self, case: Case, progress: bool = True) -> Record:
        """Time ``case``; ``progress``: a bar on stderr (a line every tenth when not a terminal)."""
        from mhtrack.progress import Progress
        state = case.setup(self.rng)
        for _ in range(case.warmup):
            case.ours(state)
            if case.reference is not None:
                case.reference(state)
        ours, ref = [], []
        bar = Progress(case.repeats, f"  {case.name} [{case.size}]", unit="runs", enabled=progress)
        for i in range(case.repeats):
            if i % 5 == 0:  # fresh inputs now and then, so that no cache flatters either side
                state = case.setup(self.rng)
                case.ours(state)
            t0 = time.perf_counter()
            case.ours(state)
            ours.append((time.perf_counter() - t0) * 1e3)
            if case.reference is not None:
                t0 = time.perf_counter()
                case.reference(state)
                ref.append((time.perf_counter() - t0) * 1e3)
            bar.update()
        bar.close()
        ours_ms = statistics.median(ours)
        ref_ms = statistics.median(ref) if ref else None
        achieved = case.bytes_moved / (ours_ms / 1e3) / 1e9 if case.bytes_moved else 0.0
        return Record(
            name=case.name, size=case.size, device=self.device.info.label, ours_ms=ours_ms,
            ours_spread_ms=_spread(ours), reference=case.reference_name, reference_ms=ref_ms,
            reference_spread_ms=_spread(ref) if ref else None,
            speedup=(ref_ms / ours_ms) if ref_ms else None, bytes=case.bytes_moved,
            bandwidth_fraction=(achieved / self.bandwidth_gbs) if case.bytes_moved else None,
            extra=case.extra(state) if case.extra else {}, benchmark=case.benchmark,
        )


def machine_line(device) -> str:
    threads = os.environ.get("OMP_NUM_THREADS") or str(os.cpu_count())
    return (f"{platform.node()} ({platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
            f"{threads} threads for the references); device: {device.info.label}")


def table(records: list[Record], bandwidth_gbs: float) -> str:
    lines = [f"copy bandwidth (read + write): {bandwidth_gbs:.1f} GB/s", "",
             "| benchmark | size | ours ms | reference | ref ms | speedup | MB moved | of bandwidth | notes |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        ref = f"{r.reference_ms:.2f} ± {r.reference_spread_ms:.2f}" if r.reference_ms is not None else "-"
        speed = f"{r.speedup:.2f}×" if r.speedup is not None else "-"
        frac = f"{100 * r.bandwidth_fraction:.0f} %" if r.bandwidth_fraction is not None else "-"
        notes = ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in r.extra.items())
        lines.append(f"| {r.name} | {r.size} | {r.ours_ms:.2f} ± {r.ours_spread_ms:.2f} | {r.reference} | "
                     f"{ref} | {speed} | {r.bytes / 1e6:.1f} | {frac} | {notes} |")
    return "\n".join(lines)


def commit() -> str | None:
    """The checkout's commit (short hash, ``+`` where the tree differs from it); None outside git."""
    import subprocess
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return head + ("+" if dirty else "")


def save_json(records: list[Record], path, device, bandwidth_gbs: float, date: str | None = None) -> None:
    """One run's records with what bench.report needs to show them: the UTC date and time
    (ISO 8601), the machine and device, the commit and the copy bandwidth (GB/s)."""
    import datetime
    date = date or datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    result = {"date": date, "machine": machine_line(device), "commit": commit(), "bandwidth_gbs": bandwidth_gbs,
              "records": [asdict(r) for r in records]}
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(result, fh, indent=1)
