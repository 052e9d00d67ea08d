"""Issue 26's stress run (:mod:`bench.stress`), scaled down to seconds: a subscription flood, idle
connections, subscribers, garbage lines, requests of other origins and controls without the token
at once, against the fake engine. Every bar of the 60 s run must hold here too."""

import pytest

from bench import stress
from server_helpers import FakeEngine

pytestmark = [pytest.mark.server, pytest.mark.slow]

FPS = 40.0
# a tenth of the counts; the idle timeout short, so that the idle connections and the
# garbage sender are closed and come back several times within the 5 s of load
PLAN = stress.Plan(seconds=5.0, unloaded_seconds=3.0, warmup_seconds=0.5, subscriptions=2000, idle=20,
                   subscribers=10, garbage_every_s=0.25, robot_every_s=0.1, idle_timeout_s=1.0)


def test_the_stress_run_meets_every_bar():
    report = stress.run(FakeEngine(n_targets=5, fps=FPS), PLAN)
    print(stress.table(report))
    rows = {r["check"]: r for r in report["checks"]}
    assert {"subscribers get every frame", "robot ping", "engine frame rate", "control without the token",
            "requests of other origins"} <= set(rows)
    for r in report["checks"]:
        assert r["ok"], f"{r['check']}: {r['measured']} (bar: {r['bar']})"
    assert report["seen"]["idle"]["idle_timeout"] >= PLAN.idle  # the idle ones were closed and came back
