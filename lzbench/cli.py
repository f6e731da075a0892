"""The `lzbench` command. Thin: parses arguments, then calls one module per sub-command.

Each module in `lzbench.commands` has a docstring (its help), `add_arguments(parser)` and
`run(args) -> int`. Modules import heavy packages (torch, open3d) inside `run`, so `--help` is fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from lzbench.errors import LzbenchError

COMMANDS = {
    "methods": "lzbench.commands.listing",
    "datasets": "lzbench.commands.listing",
    "backends": "lzbench.commands.listing",
    "generate": "lzbench.commands.generate",
    "train": "lzbench.commands.train",
    "run": "lzbench.commands.run",
    "report": "lzbench.commands.report",
    "compare": "lzbench.commands.compare",
    "export": "lzbench.commands.export",
    "time": "lzbench.commands.time",
    "merge": "lzbench.commands.merge",
    "import": "lzbench.commands.importer",
    "prelabel": "lzbench.commands.prelabel",
    "sites": "lzbench.commands.sites",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lzbench",
        description="Benchmark LiDAR landing-zone detectors: generate or import data, run methods, "
        "report the LZDM paper's tables, compare against a baseline.",
        epilog="Run 'lzbench COMMAND --help' for the options of one command.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        doc = (module.__doc__ or "").strip()
        summary = getattr(module, "SUMMARY", {}).get(name) or doc.splitlines()[0] if doc else name
        p = sub.add_parser(name, help=summary, description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
        adder = getattr(module, f"add_arguments_{name}", None) or module.add_arguments
        adder(p)
        p.set_defaults(_run=getattr(module, f"run_{name}", None) or module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except LzbenchError as exc:
        print(f"lzbench: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("lzbench: interrupted; finished cells are kept, run again to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
