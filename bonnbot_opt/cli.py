"""The ``bonnbot-opt`` command.

Sub-commands live in :mod:`bonnbot_opt.commands`, one module per topic; each module defines
``register(subparsers)`` that adds its parsers and sets ``func`` (a callable taking the parsed
namespace and returning an exit code). Modules are discovered, so adding a command touches no
other file. Handlers import heavy libraries lazily so that ``--help`` stays fast.

Error policy (DESIGN §3): a ``ValueError`` (our ``InvalidInputError`` and friends, or a bad value
met while parsing) prints one line ``bonnbot-opt: error: <field>: <rule>`` on stderr and exits 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
from collections.abc import Sequence

from bonnbot_opt import commands as _commands


class _Parser(argparse.ArgumentParser):
    """argparse, but usage errors are one line (argparse prints the usage block by default)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="bonnbot-opt",
        description="Planner and control stack for precision weeding robots (BonnBot-I and beyond).",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for info in sorted(pkgutil.iter_modules(_commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{_commands.__name__}.{info.name}")
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=[logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)],
        format="%(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:  # bad input: one line, exit 2, never a traceback
        print(f"bonnbot-opt: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:  # missing file, permission, port in use
        print(f"bonnbot-opt: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("bonnbot-opt: interrupted", file=sys.stderr)
        return 130


def _one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    return " ".join(text.split())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
