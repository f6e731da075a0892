"""List registered methods, datasets or backends, optionally filtered by a glob pattern."""

from __future__ import annotations

import argparse
import fnmatch
import inspect
import json

SUMMARY = {
    "methods": "List the registered methods (name, input, parameter count).",
    "datasets": "List the registered datasets (name, kind).",
    "backends": "List the inference backends in run order (name, available here or why not).",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("pattern", nargs="*", default=["*"], help="glob patterns, e.g. 'cenet-*' (default: all)")
    p.add_argument("--json", action="store_true", help="print JSON records instead of a table")


def method_records(patterns: list[str]) -> list[dict]:
    from lzbench.registry import get_method_class, list_methods

    out = []
    for name in list_methods(patterns):
        cls = get_method_class(name)
        out.append(
            {
                "name": name,
                "input": cls.input,
                "params": int(cls.reference_params),
                "learned": bool(cls.learned),
                "description": cls.description,
            }
        )
    return out


def dataset_records(patterns: list[str]) -> list[dict]:
    from lzbench.registry import get_dataset_class, list_datasets

    out = []
    for name in list_datasets(patterns):
        cls = get_dataset_class(name)
        out.append({"name": name, "kind": getattr(cls, "kind", "real"), "description": getattr(cls, "description", "")})
    return out


def backend_records(patterns: list[str]) -> list[dict]:
    """Backends in run order; `available` is checked here and now (runtime installed, device found)."""
    from lzbench.backends import get_backend_class, list_backends

    out = []
    for name in list_backends():
        if not any(fnmatch.fnmatchcase(name, p) for p in patterns):
            continue
        try:
            cls = get_backend_class(name)
        except ImportError as exc:  # a third-party backend whose module is missing: list it, say why
            out.append({"name": name, "available": False, "reason": f"cannot import: {exc}", "description": ""})
            continue
        reason = cls.unavailable_reason()
        doc = inspect.getdoc(cls) or ""
        out.append(
            {
                "name": name,
                "available": reason is None,
                "reason": reason,
                "description": doc.splitlines()[0] if doc else "",
            }
        )
    return out


def _print(records: list[dict], as_json: bool, cols: list[str]) -> int:
    if as_json:
        print(json.dumps(records, indent=2))
        return 0
    widths = [
        max(
            [len(c)]
            + [len(f"{r[c]:,}" if isinstance(r[c], int) and not isinstance(r[c], bool) else str(r[c])) for r in records]
        )
        for c in cols
    ]
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths)))
    for r in records:
        cells = [f"{r[c]:,}" if isinstance(r[c], int) and not isinstance(r[c], bool) else str(r[c]) for c in cols]
        print("  ".join(v.ljust(w) for v, w in zip(cells, widths)))
    return 0


def run_methods(args: argparse.Namespace) -> int:
    return _print(method_records(args.pattern), args.json, ["name", "input", "params", "description"])


def run_datasets(args: argparse.Namespace) -> int:
    return _print(dataset_records(args.pattern), args.json, ["name", "kind", "description"])


def run_backends(args: argparse.Namespace) -> int:
    records = backend_records(args.pattern)
    if args.json:
        return _print(records, True, [])
    rows = [
        {
            "name": r["name"],
            "available": "yes" if r["available"] else f"no: {r['reason']}",
            "description": r["description"],
        }
        for r in records
    ]
    # the reason a backend is unavailable can be long: last, so it does not widen the other columns
    return _print(rows, False, ["name", "description", "available"])


run = run_methods
