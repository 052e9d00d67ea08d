"""``python -m bench.report RESULT.json ... [--doc docs/benchmarks.md]``: the latest result of each
benchmark into its section of the benchmarks page.

The files are what ``python -m bench NAMES --json RESULT.json`` writes. For every benchmark they
hold (``bgsub``, ``tvl1``, ...), the run of the latest date is kept and its section ``## NAME`` of
the page is written anew from it: the command, machine, date and commit, and the harness's table.
A benchmark without a section gets one at the end; the other sections stay as they are, and the
runs before are in the page's git history.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from bench.harness import Record, table

DOC = Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md"
KEYS = ("date", "machine", "commit", "bandwidth_gbs", "records")


class ReportError(ValueError):
    pass


def load(path) -> dict:
    """A ``--json`` result; ReportError for a file that is not one (e.g. of an older harness)."""
    try:
        result = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ReportError(f"{path}: cannot read it as JSON ({exc})") from None
    if not isinstance(result, dict) or any(k not in result for k in KEYS):
        raise ReportError(f"{path}: not a result of python -m bench --json (needs {', '.join(KEYS)})")
    if any(not r.get("benchmark") for r in result["records"]):
        raise ReportError(f"{path}: records without the benchmark they belong to")
    return result


def latest(results: list[dict]) -> dict[str, tuple[dict, list[Record]]]:
    """Per benchmark, the result of the latest date that holds it, and its records there."""
    best: dict[str, tuple[dict, list[Record]]] = {}
    for result in sorted(results, key=lambda r: r["date"]):  # ISO 8601 UTC: sorts as it reads
        for name in dict.fromkeys(r["benchmark"] for r in result["records"]):
            best[name] = (result, [Record(**r) for r in result["records"] if r["benchmark"] == name])
    return best


def section(name: str, result: dict, records: list[Record]) -> str:
    """The page's section of one benchmark's run."""
    commit = f", commit {result['commit']}" if result["commit"] else ""
    return (f"## {name}\n\n`python -m bench {name}`, {result['machine']}, {result['date']}{commit}.\n\n"
            f"{table(records, result['bandwidth_gbs'])}\n")


def update(text: str, sections: dict[str, str]) -> str:
    """``text`` with each ``## NAME`` section (up to the next ``## ``) replaced by ``sections[NAME]``;
    names it has no section for are appended, in the order given."""
    for name, body in sections.items():
        found = re.search(rf"^## {re.escape(name)}\n.*?(?=^## |\Z)", text, flags=re.M | re.S)
        if found:
            text = text[:found.start()] + body + ("\n" if found.end() < len(text) else "") + text[found.end():]
        else:
            text = text.rstrip("\n") + "\n\n" + body
    return text


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.report", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", nargs="+", type=Path, metavar="RESULT.json", help="python -m bench --json files")
    parser.add_argument("--doc", type=Path, default=DOC,
                        help=f"page to update (default: {DOC.relative_to(DOC.parents[1])})")
    args = parser.parse_args(argv)
    try:
        best = latest([load(p) for p in args.results])
    except ReportError as exc:
        print(f"python -m bench.report: {exc}", file=sys.stderr)
        return 2
    sections = {name: section(name, result, records) for name, (result, records) in sorted(best.items())}
    args.doc.write_text(update(args.doc.read_text(encoding="utf-8"), sections), encoding="utf-8")
    for name, (result, _) in sorted(best.items()):
        print(f"{args.doc}: ## {name} from the run of {result['date']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
