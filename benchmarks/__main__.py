"""``python -m benchmarks``: run every ``bench_*`` module and print one table."""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import sys

import benchmarks
from benchmarks._harness import Row


def _fmt(v: float | None) -> str:
    if v is None:
        return ""
    return f"{v:.4g}"


def main() -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="smaller cases, for a smoke run")
    ap.add_argument("--only", action="append", default=[], help="topic(s) to run, e.g. core")
    ap.add_argument("--format", choices=["table", "json"], default="table")
    args = ap.parse_args()
    rows: list[Row] = []
    for info in sorted(pkgutil.iter_modules(benchmarks.__path__), key=lambda m: m.name):
        if not info.name.startswith("bench_"):
            continue
        topic = info.name.removeprefix("bench_")
        if args.only and topic not in args.only:
            continue
        module = importlib.import_module(f"benchmarks.{info.name}")
        print(f"# running {topic} ...", file=sys.stderr, flush=True)
        new = module.run(args.quick)
        rows += new
        if args.format == "table":
            for r in new:
                _print_row(r)
    if args.format == "json":
        print(json.dumps([r.to_dict() for r in rows], indent=2))
    failed = [r for r in rows if r.ok is False]
    print(f"# {len(rows)} rows, {len(failed)} short of target", file=sys.stderr)
    return 0


_header_done = False


def _print_row(r: Row) -> None:
    global _header_done
    cols = f"{'topic':<10} {'case':<52} {'value':>11} {'unit':<6} {'baseline':>11} {'vs':<14} {'ratio':>9}  target / ok"
    if not _header_done:
        print(cols)
        print("-" * len(cols))
        _header_done = True
    ok = "" if r.ok is None else ("ok" if r.ok else "SHORT")
    print(
        f"{r.topic:<10} {r.case:<52} {_fmt(r.value):>11} {r.unit:<6} {_fmt(r.baseline):>11} "
        f"{r.baseline_name:<14} {_fmt(r.ratio):>9}  {r.target} {ok} {r.extra}".rstrip(),
        flush=True,
    )


if __name__ == "__main__":
    sys.exit(main())
