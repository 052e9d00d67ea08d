"""The benchmark harness measures what it says: a device copy of known size against numpy's."""

import numpy as np
import pyopencl as cl

from bench.harness import Case, Suite, copy_bandwidth_gbs, table


def test_copy_bandwidth_is_positive_and_finite(device):
    bw = copy_bandwidth_gbs(device, nbytes=4 << 20, repeats=3)
    assert np.isfinite(bw) and bw > 0.01


def test_suite_runs_a_case_and_reports_ratio(device):
    n = 1 << 20

    def setup(rng):
        host = rng.uniform(1, 2, n).astype(np.float32)
        return {"host": host, "src": device.to_device(host), "dst": device.empty(host.nbytes),
                "out": np.empty_like(host)}

    def ours(s):
        cl.enqueue_copy(device.queue, s["dst"], s["src"], byte_count=s["host"].nbytes)
        device.queue.finish()

    def reference(s):
        np.copyto(s["out"], s["host"])

    def extra(s):
        back = np.empty_like(s["host"])
        cl.enqueue_copy(device.queue, back, s["dst"])
        return {"max_abs_error": float(np.abs(back - s["host"]).max())}

    suite = Suite(device)
    rec = suite.run_case(Case("copy", "4 MB", setup, ours, reference, "numpy.copyto", 2 * n * 4,
                              repeats=6, warmup=1, extra=extra), progress=False)
    assert rec.ours_ms > 0 and rec.reference_ms > 0
    assert rec.speedup == rec.reference_ms / rec.ours_ms
    assert rec.extra["max_abs_error"] == 0.0
    assert 0 < rec.bandwidth_fraction < 10
    text = table([rec], suite.bandwidth_gbs)
    assert "| copy | 4 MB |" in text and "numpy.copyto" in text


def test_progress_is_the_commands_plain_lines_when_not_a_terminal(device, capsys):
    """The harness reports progress as every mhtrack command does (mhtrack.progress): a log gets
    plain lines and a summary, not a line redrawn with carriage returns."""
    suite = Suite(device)
    suite.run_case(Case("noop", "1", lambda rng: None, lambda s: None, None, "-", 0, repeats=5, warmup=0))
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = err.splitlines()
    assert lines[0].startswith("  noop [1]: run 1/5 (20 %)") and lines[-2].startswith("  noop [1]: run 5/5 (100 %)")
    assert lines[-1].startswith("  noop [1]: 5 runs in ")
