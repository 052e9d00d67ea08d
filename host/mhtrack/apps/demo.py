"""``mhtrack demo``: the simulated lab end to end — render a thesis scenario, track it, evaluate
the tracks against the exact ground truth and print a summary."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

DEFAULT_SCENARIO = "s5_2_1_four_targets"


def scenario_path(name: str) -> Path:
    """A shipped scenario by name (``configs/scenarios/<name>.toml``), or a path to one."""
    p = Path(name)
    if p.suffix == ".toml" and p.is_file():
        return p
    shipped = Path(str(resources.files("mhtrack.configs") / "scenarios" / f"{name}.toml"))
    if not shipped.is_file():
        available = sorted(q.stem for q in shipped.parent.glob("*.toml"))
        raise FileNotFoundError(f"no scenario {name!r}; shipped: {', '.join(available)}")
    return shipped


def run(out, scenario: str = DEFAULT_SCENARIO, frames: int | None = None, config=None,
        progress: bool = True) -> dict:
    """Simulate ``scenario`` into ``out/sim``, track it into ``out/run``, evaluate into
    ``out/eval`` inside the tracking area in force (the scenario's, unless ``config`` sets one);
    returns the metrics. Without ``config``: the built-in one."""
    from mhtrack import evaluation
    from mhtrack.apps import track
    from mhtrack.config import Config, load_config
    from mhtrack.simulator.scenario import load_scenario
    from mhtrack.simulator.writer import simulate
    out = Path(out)
    sc = load_scenario(scenario_path(scenario))
    sim = simulate(sc, out / "sim", frames, overwrite=True, progress=progress)
    track.run(sim, config or Config(), out / "run", progress=progress, overwrite=True)
    area = load_config(out / "run" / "config.toml").areas.tracking_area
    gt = evaluation.within_area(evaluation.read_positions(sim / "gt.csv"), area)
    tracks = evaluation.within_area(evaluation.read_positions(out / "run" / "tracks.csv"), area)
    metrics, per_target = evaluation.evaluate(gt, tracks)
    metrics["area"] = list(area)
    evaluation.write_report(metrics, per_target, out / "eval", evaluation.read_events(out / "run" / "events.jsonl"))
    return metrics
