"""List registered methods or datasets, optionally filtered by a glob pattern."""

from __future__ import annotations

import argparse
import json

SUMMARY = {"methods": "list registered methods (name, input, parameter count)",
           "datasets": "list registered datasets (name, kind)"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("pattern", nargs="*", default=["*"], help="glob patterns, e.g. 'cenet-*' (default: all)")
    p.add_argument("--json", action="store_true", help="print JSON records instead of a table")


def method_records(patterns: list[str]) -> list[dict]:
    from lzbench.registry import get_method_class, list_methods

    out = []
    for name in list_methods(patterns):
        cls = get_method_class(name)
        out.append({"name": name, "input": cls.input, "params": int(cls.reference_params),
                    "learned": bool(cls.learned), "description": cls.description})
    return out


def dataset_records(patterns: list[str]) -> list[dict]:
    from lzbench.registry import _DATASETS, list_datasets

    return [{"name": n, "kind": getattr(_DATASETS[n], "kind", "real"),
             "description": getattr(_DATASETS[n], "description", "")} for n in list_datasets(patterns)]


def _print(records: list[dict], as_json: bool, cols: list[str]) -> int:
    if as_json:
        print(json.dumps(records, indent=2))
        return 0
    widths = [max([len(c)] + [len(f"{r[c]:,}" if isinstance(r[c], int) and not isinstance(r[c], bool)
                                  else str(r[c])) for r in records]) for c in cols]
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths)))
    for r in records:
        cells = [f"{r[c]:,}" if isinstance(r[c], int) and not isinstance(r[c], bool) else str(r[c]) for c in cols]
        print("  ".join(v.ljust(w) for v, w in zip(cells, widths)))
    return 0


def run_methods(args: argparse.Namespace) -> int:
    return _print(method_records(args.pattern), args.json, ["name", "input", "params", "description"])


def run_datasets(args: argparse.Namespace) -> int:
    return _print(dataset_records(args.pattern), args.json, ["name", "kind", "description"])


run = run_methods
