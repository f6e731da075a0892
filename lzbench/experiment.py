"""Experiment configs: what `lzbench run --config` and `lzbench train --config` read (docs/configs.md).

One owner of the config schema, its validation, the `--set` syntax and the resolved form that
`--dump-config` prints and results.json stores as "config". A config is YAML:

    methods: [scherer, cenet-ortho]          # names or globs, a list or a comma string
    datasets: [holyrood-paradise-sim]        # real data as semantickitti:PATH
    backends: [torch, onnxruntime]
    scale: quick                             # smoke | quick | paper
    seeds: [0, 1, 2]                         # or one int
    metric_mode: strict                      # strict | reference
    selection: holdout                       # holdout (default) | val (the paper's practice)
    train_on: [holyrood-paradise-sim]        # fit on these, evaluate on `datasets` (default: each on itself)
    options:                                 # per-method options over the scale's presets
      cenet-ortho: {width: 0.5}

Precedence, lowest first: the built-in defaults (every method, the three synthetic presets, torch,
quick, seed 0, strict), the file, the command-line flags; `--set` goes over the file's `options`.
Every key is optional; an unknown one is refused with a message naming the file and the key.
Option values are checked by the method's typed options (`lzbench.method.resolve_options`) before
any data is generated or any network trained.
"""

from __future__ import annotations

import ast
import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from lzbench.errors import DataError, LzbenchError, OptionError, UnknownNameError

KEYS = ("methods", "datasets", "backends", "scale", "seeds", "metric_mode", "selection", "train_on", "options")
DEFAULT_BACKENDS = ("torch",)
DEFAULT_SCALE = "quick"
DEFAULT_SEEDS = (0,)
DEFAULT_METRIC_MODE = "strict"
DEFAULT_SELECTION = "holdout"  # lzbench.pipeline.holdout


@dataclass
class Experiment:
    """A config as given (a file, flags, or both merged): None means "not set here"."""

    methods: list[str] | None = None
    datasets: list[str] | None = None
    backends: list[str] | None = None
    scale: str | None = None
    seeds: list[int] | None = None
    metric_mode: str | None = None
    selection: str | None = None
    train_on: list[str] | None = None
    options: dict[str, dict[str, Any]] = field(default_factory=dict)
    # where each (method, option) was set, for messages: a file path or "--set"
    origins: dict[tuple[str, str], str] = field(default_factory=dict)
    source: Path | None = None


@dataclass(frozen=True)
class ResolvedExperiment:
    """Every setting decided: names resolved, seeds checked, options validated (`resolve`)."""

    methods: tuple[str, ...]
    datasets: tuple[str, ...]
    backends: tuple[str, ...]
    scale: str
    seeds: tuple[int, ...]
    metric_mode: str
    options: dict[str, dict[str, Any]]
    selection: str = DEFAULT_SELECTION
    train_on: tuple[str, ...] | None = None  # None: each dataset is fitted on itself

    def as_dict(self) -> dict[str, Any]:
        """The config in the file's own schema (plain lists, JSON- and YAML-able): loading it back
        gives this experiment again."""
        return {
            "methods": list(self.methods),
            "datasets": list(self.datasets),
            "backends": list(self.backends),
            "scale": self.scale,
            "seeds": list(self.seeds),
            "metric_mode": self.metric_mode,
            "selection": self.selection,
            **({"train_on": list(self.train_on)} if self.train_on else {}),
            "options": {m: {k: _plain(v) for k, v in opts.items()} for m, opts in self.options.items()},
        }

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.as_dict(), sort_keys=False, default_flow_style=None)


# ---- reading ----------------------------------------------------------------------------------------
def load_experiment(path: str | Path) -> Experiment:
    """Read and check an experiment config file; DataError naming the file for any problem."""
    p = Path(path)
    if not p.is_file():
        raise DataError(p, "no such experiment config file" if not p.exists() else "is not a file")
    try:
        doc = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise DataError(p, f"not valid YAML: {' '.join(str(exc).split())}") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(p, f"cannot read: {exc}") from exc
    return experiment_from_dict({} if doc is None else doc, p)


def experiment_from_dict(doc: Any, where: str | Path | None = None) -> Experiment:
    """An Experiment from a parsed config (a dict in the file's schema); `where` names it in errors."""
    if not isinstance(doc, dict):
        raise DataError(where, f"an experiment config is a mapping of {', '.join(KEYS)}, not a {type(doc).__name__}")
    unknown = [k for k in doc if k not in KEYS]
    if unknown:
        raise DataError(where, f"unknown key {unknown[0]!r}; known keys: {', '.join(KEYS)}")
    exp = Experiment(source=Path(where) if where is not None else None)
    exp.methods = _names(doc, "methods", where)
    exp.datasets = _names(doc, "datasets", where)
    exp.backends = _names(doc, "backends", where)
    exp.train_on = _names(doc, "train_on", where)
    for key in ("scale", "metric_mode", "selection"):
        value = doc.get(key)
        if value is not None and not isinstance(value, str):
            raise DataError(where, f"{key} is {value!r}, not a name")
        setattr(exp, key, value)
    if doc.get("seeds") is not None:
        exp.seeds = _seeds(doc["seeds"], where)
    options = doc.get("options") or {}
    if not isinstance(options, dict):
        raise DataError(where, "options is not a mapping of method names to their options")
    for method, opts in options.items():
        if not isinstance(opts, dict) or not all(isinstance(k, str) for k in (opts or {})):
            raise DataError(where, f"options.{method} is not a mapping of option names to values")
        exp.options[str(method)] = dict(opts)
        for key in opts:
            exp.origins[(str(method), key)] = str(where) if where is not None else "the config"
    return exp


def _names(doc: dict[str, Any], key: str, where: str | Path | None) -> list[str] | None:
    value = doc.get(key)
    if value is None:
        return None
    items = value.split(",") if isinstance(value, str) else value
    if not isinstance(items, list) or not all(isinstance(v, str) for v in items):
        raise DataError(where, f"{key} is {value!r}: give a list of names or a comma string")
    names = [v.strip() for v in items if v.strip()]
    if not names:
        raise DataError(where, f"{key} is empty")
    return names


def _seeds(value: Any, where: str | Path | None) -> list[int]:
    items = value.split(",") if isinstance(value, str) else value if isinstance(value, list) else [value]
    seeds: list[int] = []
    for item in items:
        seed = int(item.strip()) if isinstance(item, str) and item.strip().isdigit() else item
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise DataError(where, f"seed {item!r} is not a whole number >= 0")
        if seed in seeds:
            raise DataError(where, f"seed {seed} is given twice")
        seeds.append(seed)
    if not seeds:
        raise DataError(where, "seeds is empty")
    return seeds


def parse_seeds(text: str) -> list[int]:
    """`--seeds 0,1,2` (LzbenchError naming the flag for a bad or repeated seed)."""
    return _seeds(text, "--seeds")


# ---- --set ------------------------------------------------------------------------------------------
def parse_value(text: str) -> Any:
    """A `--set` value: a YAML scalar or flow collection (0.5, true, nearest, [1, 2], {a: 1}).

    An unquoted value that YAML reads as a string but that is a Python literal is taken as that
    literal, so the older `--set` forms keep working: None, 1e-3 (YAML 1.1 wants 1.0e-3), (1, 0.5).
    """
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise LzbenchError(f"--set value {text!r} is not valid YAML: {' '.join(str(exc).split())}") from exc
    if isinstance(value, str) and value == text.strip():
        try:
            return ast.literal_eval(value)
        except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
            return value
    return value


def parse_set(items: Sequence[str]) -> list[tuple[str | None, str, Any]]:
    """`--set METHOD.OPTION=VALUE` (or `OPTION=VALUE`, for every method of the command) as
    (method or None, option, value), in the order given."""
    out: list[tuple[str | None, str, Any]] = []
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise LzbenchError(f"--set wants METHOD.OPTION=VALUE or OPTION=VALUE, got {item!r}")
        method, dot, option = key.rpartition(".")
        if dot and (not method or not option):
            raise LzbenchError(f"--set wants METHOD.OPTION=VALUE, got {item!r}")
        out.append((method or None, option, parse_value(value)))
    return out


# ---- merging and resolving --------------------------------------------------------------------------
def merge(base: Experiment, over: Experiment) -> Experiment:
    """`over`'s settings where it has them, else `base`'s; options merged per method, `over` on top."""
    merged = Experiment(source=base.source or over.source)
    for f in ("methods", "datasets", "backends", "scale", "seeds", "metric_mode", "selection", "train_on"):
        mine = getattr(over, f)
        setattr(merged, f, mine if mine is not None else getattr(base, f))
    for src in (base, over):
        for method, opts in src.options.items():
            merged.options.setdefault(method, {}).update(opts)
        merged.origins.update(src.origins)
    return merged


def with_sets(exp: Experiment, sets: Sequence[tuple[str | None, str, Any]], methods: Sequence[str]) -> Experiment:
    """`exp` with `--set` overrides applied: an unprefixed one to each of `methods`."""
    out = dataclasses.replace(exp, options={m: dict(o) for m, o in exp.options.items()}, origins=dict(exp.origins))
    for method, option, value in sets:
        for m in [method] if method is not None else methods:
            out.options.setdefault(m, {})[option] = value
            out.origins[(m, option)] = "--set"
    return out


def resolve(
    exp: Experiment,
    sets: Sequence[tuple[str | None, str, Any]] = (),
    *,
    default_methods: Sequence[str] | None = None,
    default_datasets: Sequence[str] | None = None,
    what: str = "run",
) -> ResolvedExperiment:
    """Names resolved (globs, comma lists) and checked, defaults filled, options validated.

    `default_methods` / `default_datasets` None: the command needs them given (`lzbench train`).
    Options for a method this experiment does not run are dropped when they come from a file (one
    config may serve several runs), refused when they come from `--set`.
    """
    from lzbench.method import MethodOptions
    from lzbench.metrics import MODES
    from lzbench.registry import get_method_class, list_datasets, list_methods
    from lzbench.runner.plan import resolve_names
    from lzbench.scales import get_scale

    where = exp.source
    if exp.methods is None and default_methods is None:
        raise LzbenchError(f"`lzbench {what}` needs a method: give one, or methods: in --config")
    if exp.datasets is None and default_datasets is None:
        raise LzbenchError(f"`lzbench {what}` needs a dataset: give --dataset, or datasets: in --config")
    known = list_methods()
    methods = resolve_names("method", exp.methods, known, default_methods or [])
    datasets = resolve_names("dataset", exp.datasets, list_datasets(), default_datasets or [])
    scale = exp.scale or DEFAULT_SCALE
    get_scale(scale)
    metric_mode = exp.metric_mode or DEFAULT_METRIC_MODE
    if metric_mode not in MODES:
        raise UnknownNameError("metric mode", metric_mode, list(MODES))
    from lzbench.pipeline.holdout import SELECTIONS

    selection = exp.selection or DEFAULT_SELECTION
    if selection not in SELECTIONS:
        raise UnknownNameError("selection", selection, list(SELECTIONS))
    train_on = resolve_names("dataset", exp.train_on, list_datasets(), []) if exp.train_on else None
    full = with_sets(exp, sets, methods)
    options: dict[str, dict[str, Any]] = {}
    for method, opts in full.options.items():
        if method not in known:
            if where is None or _from_set(full, method):
                raise UnknownNameError("method", method, known)
            raise DataError(where, f"options.{method}: unknown method {method!r}; known methods: {', '.join(known)}")
        if method not in methods:
            if _from_set(full, method):
                raise LzbenchError(
                    f"--set {method}.OPTION: {method} is not among the methods of this {what} ({', '.join(methods)})"
                )
            continue
        cls = get_method_class(method)
        if cls.Options is not MethodOptions:  # typed options: checked now, before any data or training
            try:
                cls.resolve_options(scale, opts)
            except OptionError as exc:
                origin = full.origins.get((method, exc.option))
                if origin is None or origin == "--set":
                    raise
                raise OptionError(
                    exc.method, exc.option, f"{exc.problem} (set in {origin})", exc.allowed, exc.allowed_label
                ) from None
        if opts:
            options[method] = dict(opts)
    return ResolvedExperiment(
        methods=tuple(methods),
        datasets=tuple(datasets),
        backends=tuple(exp.backends or DEFAULT_BACKENDS),
        scale=scale,
        seeds=tuple(exp.seeds or DEFAULT_SEEDS),
        metric_mode=metric_mode,
        options={m: options[m] for m in methods if m in options},
        selection=selection,
        train_on=tuple(train_on) if train_on else None,
    )


def _from_set(exp: Experiment, method: str) -> bool:
    return any(m == method and origin == "--set" for (m, _), origin in exp.origins.items())


def _plain(value: Any) -> Any:
    """Tuples as lists, recursively: what JSON and YAML write, and what option types accept."""
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    return value
