"""What each test file costs, as a Markdown table: the suite's price list.

    python -m tests.tools.timetable                 # runs the whole suite, then tabulates
    python -m tests.tools.timetable -- -m "not slow"   # any pytest arguments after --
    python -m tests.tools.timetable --from times.json  # a record made earlier
    python -m tests.tools.timetable --junit report.xml # pytest's --junitxml (no tiers)

The table gives, per file, its tests, its seconds in each tier (``slow``, or the fast
``not slow``) and its share of the whole, and then the slowest tests. Seconds are the
tests' own (setup, call and teardown); the wall time, with collection, is given below
the table. It exits with pytest's status, so a failing run is not mistaken for a price.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from collections import defaultdict
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]


def table(record: dict[str, Any], slowest: int = 15, min_seconds: float = 0.0) -> str:
    tests = record["tests"]
    per_file: dict[str, dict[str, float]] = defaultdict(lambda: {"n": 0, "fast": 0.0, "slow": 0.0})
    for t in tests:
        row = per_file[t["file"]]
        row["n"] += 1
        row["slow" if t["slow"] else "fast"] += t["seconds"]
    total = sum(r["fast"] + r["slow"] for r in per_file.values()) or 1.0
    lines = [
        "| file | tests | fast tier (s) | slow tier (s) | total (s) | share |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    ordered = sorted(per_file.items(), key=lambda kv: -(kv[1]["fast"] + kv[1]["slow"]))
    rest = {"files": 0, "n": 0, "fast": 0.0, "slow": 0.0}
    for name, r in ordered:
        both = r["fast"] + r["slow"]
        if both < min_seconds:
            rest["files"] += 1
            for key in ("n", "fast", "slow"):
                rest[key] += r[key]
            continue
        lines.append(
            f"| `{name}` | {int(r['n'])} | {r['fast']:.1f} | {r['slow']:.1f} | {both:.1f} "
            f"| {100 * both / total:.1f} % |"
        )
    if rest["files"]:
        both = rest["fast"] + rest["slow"]
        lines.append(
            f"| {int(rest['files'])} files under {min_seconds:g} s each | {int(rest['n'])} "
            f"| {rest['fast']:.1f} | {rest['slow']:.1f} | {both:.1f} | {100 * both / total:.1f} % |"
        )
    fast = sum(r["fast"] for r in per_file.values())
    slow = sum(r["slow"] for r in per_file.values())
    n_fast = sum(not t["slow"] for t in tests)
    lines.append(
        f"| **all** | {len(tests)} ({n_fast} fast) | {fast:.1f} | {slow:.1f} | {fast + slow:.1f} "
        "| 100 % |"
    )
    failed = [t["nodeid"] for t in tests if t["outcome"] == "failed"]
    lines += ["", f"Slowest {slowest} tests:", "", "| s | tier | test |", "|---:|---|---|"]
    for t in sorted(tests, key=lambda t: -t["seconds"])[:slowest]:
        tier = "slow" if t["slow"] else "fast"
        lines.append(f"| {t['seconds']:.1f} | {tier} | `{t['nodeid']}` |")
    wall = record.get("wall_s")
    if wall is not None:
        given = " ".join(record.get("args", [])) or "(none)"
        lines += [
            "",
            f"Wall time {wall:.0f} s (collection included), pytest exit "
            f"{record['exit_status']}, on {record.get('machine', '?')}; arguments: {given}.",
        ]
    if failed:
        lines += ["", f"Failed: {', '.join(failed)}"]
    return "\n".join(lines).rstrip() + "\n"


def from_junit(path: Path) -> dict[str, Any]:
    """A record from pytest's ``--junitxml`` (whose times are setup, call and teardown
    together); it names no markers, so every test is counted in the fast tier."""
    import xml.etree.ElementTree as ET

    root = ET.parse(path).getroot()
    suite = root if root.tag == "testsuite" else root.find("testsuite")
    assert suite is not None, f"{path}: no testsuite"
    tests = []
    for case in suite.iter("testcase"):
        module = case.get("classname", "")
        parts = module.split(".")
        # The class, if any, follows the module: find the longest prefix that is a file.
        for cut in range(len(parts), 0, -1):
            if (REPO / Path(*parts[:cut])).with_suffix(".py").is_file():
                file = "/".join(parts[:cut]) + ".py"
                break
        else:
            file = module
        outcome = "passed"
        if case.find("failure") is not None or case.find("error") is not None:
            outcome = "failed"
        elif case.find("skipped") is not None:
            outcome = "skipped"
        tests.append(
            {
                "nodeid": f"{file}::{case.get('name')}",
                "file": file,
                "slow": False,
                "seconds": float(case.get("time", 0.0)),
                "outcome": outcome,
            }
        )
    failures = int(suite.get("failures", 0)) + int(suite.get("errors", 0))
    return {
        "wall_s": float(suite.get("time", 0.0)),
        "exit_status": 1 if failures else 0,
        "machine": suite.get("hostname", "?"),
        "args": ["(from --junitxml)"],
        "tests": tests,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tests.tools.timetable",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--from", dest="source", type=Path, help="tabulate this --timing-json")
    parser.add_argument("--junit", type=Path, help="tabulate this --junitxml report")
    parser.add_argument("--slowest", type=int, default=15, help="slowest tests listed (15)")
    parser.add_argument(
        "--min-seconds", type=float, default=0.0, help="fold files cheaper than this into one row"
    )
    parser.add_argument("pytest_args", nargs="*", help="after --: arguments for pytest")
    args = parser.parse_args(argv)
    status = 0
    if args.junit is not None:
        record = from_junit(args.junit)
    elif args.source is not None:
        record = json.loads(args.source.read_text(encoding="utf-8"))
    else:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "times.json"
            cmd = [sys.executable, "-m", "pytest", "--timing-json", str(out), *args.pytest_args]
            status = subprocess.call(cmd, cwd=REPO)
            if not out.exists():
                print(f"pytest wrote no record (exit {status})", file=sys.stderr)
                return status or 1
            record = json.loads(out.read_text(encoding="utf-8"))
    sys.stdout.write(table(record, args.slowest, args.min_seconds))
    return status


if __name__ == "__main__":
    raise SystemExit(main())
