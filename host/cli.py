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


def _evaluate(args) -> int:
    from mhtrack import evaluation
    metrics, per_target = evaluation.evaluate(evaluation.read_positions(args.gt),
                                              evaluation.read_positions(args.tracks), args.gate)
    path = evaluation.write_report(metrics, per_target, args.out)
    print(evaluation.format_summary(metrics))
    print(f"wrote {path} and {len(per_target)} target plots")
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

    p = sub.add_parser("evaluate", help="match tracks to ground truth on the floor and write metrics and plots")
    p.add_argument("--gt", type=Path, required=True, help="ground truth CSV (frame,id,x,y,z)")
    p.add_argument("--tracks", type=Path, required=True, help="tracks CSV (frame,id,x,y,z,...)")
    p.add_argument("--out", type=Path, required=True, help="folder for metrics.json and target_<id>.png")
    p.add_argument("--gate", type=float, default=0.5, help="largest matching distance on the floor (m)")
    p.set_defaults(handler=_evaluate)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from mhtrack.camera import CalibrationError
    from mhtrack.config import ConfigError
    from mhtrack.evaluation import EvaluationError
    try:
        return args.handler(args)
    except (ConfigError, CalibrationError, EvaluationError) as exc:
        print(f"mhtrack {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mhtrack {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
