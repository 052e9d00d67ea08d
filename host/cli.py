"""The ``mhtrack`` command: one sub-command per job. Each handler imports what it needs, so that
``mhtrack config`` works without touching OpenCL."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _info(args) -> int:
    from mhtrack import device
    print(device.describe())
    return 0


def _config(args) -> int:
    from mhtrack import config
    if args.defaults:
        print(config.documented_toml(), end="")
        return 0
    cfg = config.load_config(args.check)
    print(f"{args.check}: valid" if args.check else "built-in defaults: valid")
    if args.show:
        print(config.dump_toml(cfg), end="")
    return 0


def _simulate(args) -> int:
    from mhtrack.simulator.render import SimulatorError
    from mhtrack.simulator.scenario import load_scenario
    from mhtrack.simulator.writer import simulate
    scenario = load_scenario(args.scenario)
    try:
        out = simulate(scenario, args.out, args.frames, masks=args.masks, overwrite=args.overwrite,
                       progress=not args.quiet)
    except SimulatorError as exc:
        print(f"mhtrack simulate: {exc}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(f"wrote {out}")
    return 0


def _simulate_lighting(args) -> int:
    from mhtrack.simulator.lighting import generate_lighting_images
    from mhtrack.simulator.render import SimulatorError
    try:
        out = generate_lighting_images(args.out, args.count, args.seed, tuple(args.resolution),
                                       overwrite=args.overwrite, progress=not args.quiet)
    except SimulatorError as exc:
        print(f"mhtrack simulate-lighting: {exc}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(f"wrote {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mhtrack", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("info", help="list OpenCL platforms and devices and the one mhtrack would use")
    p.set_defaults(handler=_info)

    p = sub.add_parser("config", help="validate a configuration file or print the documented defaults")
    p.add_argument("--check", type=Path, metavar="FILE", help="TOML file to validate")
    p.add_argument("--defaults", action="store_true", help="print configs/default.toml")
    p.add_argument("--show", action="store_true", help="print the configuration in force")
    p.set_defaults(handler=_config)

    p = sub.add_parser("simulate", help="render a scenario: videos, calibrations, ground truth, lighting")
    p.add_argument("scenario", type=Path, metavar="SCENARIO.toml", help="scenario file")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument("--frames", type=int, metavar="N", help="render N frames instead of the scenario's")
    p.add_argument("--masks", action="store_true", help="also write the target masks (DIR/masks/<camera>/)")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier simulation in DIR")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=_simulate)

    p = sub.add_parser("simulate-lighting", help="render labelled training images for the lighting classifier")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument("--count", type=int, default=3000, metavar="N", help="number of images (default 3000)")
    p.add_argument("--seed", type=int, default=0, help="seed of all randomness (default 0)")
    p.add_argument("--resolution", type=int, nargs=2, default=(376, 240), metavar=("W", "H"),
                   help="image size (default 376 240)")
    p.add_argument("--overwrite", action="store_true", help="replace earlier images in DIR")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=_simulate_lighting)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from mhtrack.camera import CalibrationError
    from mhtrack.config import ConfigError
    try:
        return args.handler(args)
    except (ConfigError, CalibrationError) as exc:
        print(f"mhtrack {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mhtrack {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
