"""``python -m bench [NAMES ...] [--json FILE]``: run the benchmarks and print a table.

``python -m bench accuracy --suite DIR ...`` runs the accuracy suite instead (:mod:`bench.accuracy`),
``python -m bench detection --suite DIR ...`` detection alone over a suite (:mod:`bench.detection`),
``python -m bench stress [--seconds S] ...`` the live service under issue 26's load (:mod:`bench.stress`),
``python -m bench start --suite DIR ...`` the people found at the start of each scene (:mod:`bench.start`)."""

import argparse
import datetime
import importlib
import pkgutil
import sys
from pathlib import Path

import bench
from bench.harness import Suite, machine_line, save_json, table


def available() -> list[str]:
    return sorted(m.name[len("bench_"):] for m in pkgutil.iter_modules(bench.__path__)
                  if m.name.startswith("bench_"))


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["accuracy"]:
        from bench import accuracy
        return accuracy.main(argv[1:])
    if argv[:1] == ["detection"]:
        from bench import detection
        return detection.main(argv[1:])
    if argv[:1] == ["start"]:
        from bench import start
        return start.main(argv[1:])
    if argv[:1] == ["stress"]:
        from bench import stress
        return stress.main(argv[1:])
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    parser.add_argument("names", nargs="*", help=f"benchmarks to run (default all): {', '.join(available())}")
    parser.add_argument("--json", type=Path, help="write the records, machine and date to this JSON file "
                        "(python -m bench.report puts them into docs/benchmarks.md)")
    parser.add_argument("--quick", action="store_true", help="fewer repeats (a smoke run)")
    args = parser.parse_args(argv)
    unknown = sorted(set(args.names) - set(available()))
    if unknown:
        parser.error(f"unknown benchmark(s) {', '.join(unknown)}; available: {', '.join(available())}")

    from mhtrack.device import Device
    device = Device()
    suite = Suite(device)
    for name in args.names or available():
        first = len(suite.cases)
        importlib.import_module(f"bench.bench_{name}").register(suite)
        for case in suite.cases[first:]:
            case.benchmark = name
    if args.quick:
        for case in suite.cases:
            case.repeats, case.warmup = 3, 1
    print(f"# {datetime.date.today().isoformat()} — {machine_line(device)}")
    records = [suite.run_case(c) for c in suite.cases]
    print(table(records, suite.bandwidth_gbs))
    if args.json:
        save_json(records, args.json, device, suite.bandwidth_gbs)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
