"""The Method interface: what every landing-zone detector implements.

Prediction runs in three stages so that timing and backends see the same seams:

    inputs  = method.prepare(cloud)          # projection / sampling          (numpy, CPU)
    outputs = method.forward(inputs)         # the network: a backend replaces only this stage
    labels  = method.finish(outputs, inputs, cloud)   # back-projection, KNN  -> (N,) uint8 {1, 2}

`map-crop` methods receive map crops (local frame, float32, z up); `raw-scan` methods receive raw
scans in the sensor frame. Both receive `PointCloud`s with internal labels 0/1/2 for training.

Learned methods also provide `network()` (a torch.nn.Module without auxiliary heads, for export)
and `network_inputs(inputs)` (the tuple of arrays that module takes). A backend is handed those two.

Options. A method declares its settings once, as a frozen dataclass `Options` (a `MethodOptions`
subclass: one typed field with its default per option, `Literal[...]` for named choices) and
`SCALES`, the fields each benchmark scale changes. `resolve_options` merges defaults < scale preset <
the caller's overrides, rejects unknown names, wrong types and values outside a Literal with one
`OptionError`, and returns the dataclass; the method reads `self.settings.<name>`, and `config()`
(the checkpoint key, results.json) is `settings.as_dict()` after the method, scale and seed.
"""

from __future__ import annotations

import dataclasses
import functools
import numbers
import reprlib
import types
from abc import ABC, abstractmethod
from collections.abc import Callable, Hashable, Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar, Literal, Self, TypeVar, Union, cast, get_args, get_origin, get_type_hints

import numpy as np

from lzbench.errors import DataError, OptionError
from lzbench.types import LZ, NON_LZ, PointCloud

INPUT_KINDS = ("map-crop", "raw-scan")


# ---- options ----------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class MethodOptions:
    """Base of a method's options: subclass it as a frozen dataclass, one typed field per option.

    Every field needs a default (the method's reference configuration); supported types are bool,
    int, float (ints accepted), str, Literal[...], None, unions of these, tuple[T, ...] / tuple[T, T]
    (lists accepted) and dict[K, V]. `option()` adds a normaliser or drops a None from `as_dict()`.
    """

    def as_dict(self) -> dict[str, Any]:
        """The options in field order, JSON-able: tuples become lists (as JSON would write them)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None and f.metadata.get("omit_none"):
                continue
            out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    def complete(self, method: str) -> Self:
        """Fill options derived from others and check combinations (raise OptionError); self by default.

        Subclasses return `dataclasses.replace(self, ...)` to fill derived values.
        """
        return self


def option(default: Any, *, normalise: Callable[[Any], Any] | None = None, omit_none: bool = False) -> Any:
    """A field of a MethodOptions dataclass that needs more than a plain default.

    `normalise` maps an accepted value to the stored one (e.g. `float` so that `cell=3` is stored
    as 3.0); `omit_none` leaves the option out of `as_dict()` (and so out of `config()`) while it is None,
    for options that were added after checkpoints keyed without them.
    """
    return dataclasses.field(default=default, metadata={"normalise": normalise, "omit_none": omit_none})


KEEP = ("best", "last")  # LearnedOptions.keep


@dataclasses.dataclass(frozen=True)
class LearnedOptions(MethodOptions):
    """Options every learned method takes, beside its own (subclass this instead of MethodOptions).

    `max_steps`: stop training after this many optimiser steps (None: the whole schedule), keep that
    state as the fit, and record `cut_short: true` and the steps in the fit report (results.json's
    `fit`). For smoke runs of a big configuration (`make paper-smoke`); left out of `config()` while
    None, so the checkpoints of full runs keep their keys.

    `max_samples`: the training budget in samples (optimiser steps x batch size, lzbench.nn.budget),
    rounded down to whole epochs; training also stops early once past half of it on a plateau of the
    held-out learning curve. The quick presets set it so every learned method gets about the same
    CPU time (docs/perf/training-budget.md); None (paper scale): the method's epochs, as the paper.

    `micro_batch`: gradient accumulation, each batch run as slices of at most this many samples
    (`lzbench.nn.trainer` module docstring: BatchNorm sees each slice's statistics). Taken by the
    methods that train through `lzbench.nn.trainer.Trainer`; None: the whole batch at once.
    """

    max_steps: int | None = option(None, omit_none=True)
    micro_batch: int | None = option(None, omit_none=True)
    max_samples: int | None = option(None, omit_none=True)
    # which weights the fit keeps: "best" (None: the epoch best on the selection split) or "last"
    # (the final epoch, no selection; the learning curve is still recorded): docs/perf/training-budget.md
    keep: str | None = option(None, omit_none=True)

    def complete(self, method: str) -> Self:
        if self.keep not in (None, *KEEP):
            raise OptionError(method, "keep", f"must be one of {', '.join(KEEP)}, got {self.keep!r}")
        if self.max_steps is not None and self.max_steps < 1:
            raise OptionError(method, "max_steps", f"must be at least 1 (or None), got {self.max_steps}")
        if self.micro_batch is not None and self.micro_batch < 1:
            raise OptionError(method, "micro_batch", f"must be at least 1 (or None), got {self.micro_batch}")
        if self.max_samples is not None and self.max_samples < 1:
            raise OptionError(method, "max_samples", f"must be at least 1 (or None), got {self.max_samples}")
        return self


OptionsT = TypeVar("OptionsT", bound=MethodOptions)


def resolve_options(
    options_cls: type[OptionsT],
    method: str,
    scale: str,
    scales: Mapping[str, Mapping[str, Any]],
    overrides: Mapping[str, Any],
) -> OptionsT:
    """Defaults < `scales[scale]` < `overrides`, validated against the field types of `options_cls`.

    Raises OptionError naming `method` for an unknown scale, an unknown option (listing the known
    ones), a value outside a Literal (listing the allowed ones) or of the wrong type.
    """
    if scale not in scales:
        raise OptionError(method, "scale", f"cannot be {scale!r}", [repr(k) for k in scales])
    known = [f.name for f in dataclasses.fields(options_cls)]
    for where, given in ((f" (set by scale preset {scale!r})", scales[scale]), ("", overrides)):
        unknown = sorted(set(given) - set(known))
        if unknown:
            also = f" (also unknown: {', '.join(map(repr, unknown[1:]))})" if unknown[1:] else ""
            raise OptionError(method, unknown[0], f"is unknown{where}{also}", sorted(known), "known options")
    merged = {**scales[scale], **overrides}
    hints = _option_types(cast(Hashable, options_cls))
    values: dict[str, Any] = {}
    for f in dataclasses.fields(options_cls):
        if f.name not in merged:
            continue
        value, tp = merged[f.name], hints[f.name]
        if not _accepts(value, tp):
            allowed = _literal_values(tp)
            if allowed is not None:
                raise OptionError(method, f.name, f"cannot be {reprlib.repr(value)}", allowed)
            raise OptionError(
                method, f.name, f"must be {_describe(tp)}, got {reprlib.repr(value)} ({type(value).__name__})"
            )
        normalise = f.metadata.get("normalise")
        values[f.name] = normalise(value) if normalise is not None else value
    return options_cls(**values).complete(method)


@functools.cache
def _option_types(options_cls: Hashable) -> dict[str, Any]:
    # resolved once per class: the fields' annotations are strings under `from __future__ import annotations`
    return get_type_hints(options_cls)


def _members(tp: Any) -> tuple[Any, ...]:
    """The members of a union (X | Y, Optional[X]), or (tp,)."""
    return get_args(tp) if get_origin(tp) in (Union, types.UnionType) else (tp,)


def _literal_values(tp: Any) -> list[str] | None:
    """The allowed values (as literals) of a Literal, possibly with None; None for any other type."""
    members = _members(tp)
    if not any(get_origin(m) is Literal for m in members):
        return None
    out: list[str] = []
    for m in members:
        if get_origin(m) is Literal:
            out += [repr(a) for a in get_args(m)]
        elif m is type(None):
            out.append("None")
        else:
            return None  # a Literal beside another type: the message describes the types instead
    return out


def _accepts(value: Any, tp: Any) -> bool:
    if tp is Any:
        return True
    origin, args = get_origin(tp), get_args(tp)
    if origin in (Union, types.UnionType):
        return any(_accepts(value, a) for a in args)
    if origin is Literal:  # the type first: True is not 1, 1 is not 1.0, and arrays never compare
        return any(type(value) is type(a) and value == a for a in args)
    if tp is type(None):
        return value is None
    if tp is bool:
        return isinstance(value, bool | np.bool_)
    if tp is int:
        return isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if tp is float:
        return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)
    if tp is str:
        return isinstance(value, str)
    if tp is tuple or origin is tuple:
        if not isinstance(value, tuple | list):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_accepts(v, args[0]) for v in value)
        return not args or (len(value) == len(args) and all(_accepts(v, a) for v, a in zip(value, args)))
    if tp is dict or origin is dict:
        if not isinstance(value, dict):
            return False
        return not args or all(_accepts(k, args[0]) and _accepts(v, args[1]) for k, v in value.items())
    raise TypeError(f"unsupported option type {tp!r}")  # a mistake in an Options class, not in the input


def _describe(tp: Any, plural: bool = False) -> str:
    """`tp` in words for an error message: "a number or None", "a list of ints"."""
    origin, args = get_origin(tp), get_args(tp)
    if origin in (Union, types.UnionType):
        return " or ".join(_describe(a, plural) for a in args)
    if origin is Literal:
        return ("values among " if plural else "one of ") + ", ".join(repr(a) for a in args)
    if tp is type(None):
        return "None"
    if tp is tuple or origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            inner = f"of {_describe(args[0], True)}"
        else:
            inner = f"of {len(args)} ({', '.join(_describe(a) for a in args)})" if args else ""
        return f"{'lists' if plural else 'a list'} {inner}".rstrip()
    if tp is dict or origin is dict:
        inner = f" of {_describe(args[0], True)} to {_describe(args[1], True)}" if args else ""
        return ("dicts" if plural else "a dict") + inner
    names = {
        bool: ("a bool", "bools"),
        int: ("an int", "ints"),
        float: ("a number", "numbers"),
        str: ("a string", "strings"),
        Any: ("anything", "anything"),
    }
    return names[tp][plural] if tp in names else repr(tp)


class Method(ABC):
    name: ClassVar[str] = ""  # set by @register_method
    input: ClassVar[str] = "map-crop"
    reference_params: ClassVar[int] = 0  # parameter count at the paper's configuration
    learned: ClassVar[bool] = False
    # fit() trains through lzbench.nn.Trainer, so it runs data-parallel under torchrun (`lzbench train`)
    distributed: ClassVar[bool] = False
    description: ClassVar[str] = ""
    # Typed options and their per-scale presets (module docstring). A method that keeps the base
    # `MethodOptions` takes any keyword options unchecked and reports them as given.
    Options: ClassVar[type[MethodOptions]] = MethodOptions
    SCALES: ClassVar[Mapping[str, Mapping[str, Any]]] = {}

    def __init__(self, scale: str = "quick", seed: int = 0, device: str = "cpu", **config: Any):
        self.scale = scale
        self.seed = int(seed)
        self.device = device
        # The options as passed (convpoint, fidnet and scherer record all resolved ones instead): checkpoints
        # store them as init.options and rebuild the method with create_method(**options).
        self.options: dict[str, Any] = dict(config)
        self.settings: MethodOptions = self.resolve_options(scale, config) if self._typed() else MethodOptions()

    @classmethod
    def _typed(cls) -> bool:
        return cls.Options is not MethodOptions

    @classmethod
    def resolve_options(cls, scale: str, overrides: Mapping[str, Any]) -> MethodOptions:
        """This method's options at `scale` with `overrides` (OptionError if one is bad)."""
        return resolve_options(cls.Options, cls.name, scale, cls.SCALES, overrides)

    # ---- description -------------------------------------------------------------------------
    def config(self) -> dict[str, Any]:
        """Every setting that changes the result (JSON-able); part of the checkpoint cache key."""
        options = self.settings.as_dict() if self._typed() else self.options
        return {"method": self.name, "scale": self.scale, "seed": self.seed, **options}

    @classmethod
    def options_for_dataset(cls, card: dict[str, Any]) -> dict[str, Any]:
        """Options the runner passes when it builds this method for a dataset (from its card).

        Raw-scan methods use it to pick the projection of the dataset's sensor (a Livox Avia
        rosette needs another spherical image than a VLP-16); most methods need nothing.
        """
        return {}

    def num_params(self) -> int:
        """Parameters of this instance (which may be at a reduced width)."""
        net = self.network()
        return 0 if net is None else sum(p.numel() for p in net.parameters())

    # ---- training ----------------------------------------------------------------------------
    @abstractmethod
    def fit(
        self,
        train: Sequence[PointCloud],
        val: Sequence[PointCloud],
        *,
        progress: bool = True,
        workdir: Path | None = None,
    ) -> dict[str, Any]:
        """Train or tune on labelled clouds; return a flat report (epochs, seconds, val mIoU, ...)."""

    # ---- prediction --------------------------------------------------------------------------
    @abstractmethod
    def prepare(self, cloud: PointCloud) -> dict[str, Any]: ...

    @abstractmethod
    def forward(self, inputs: dict[str, Any]) -> Any: ...

    @abstractmethod
    def finish(self, outputs: Any, inputs: dict[str, Any], cloud: PointCloud) -> np.ndarray: ...

    def predict(self, cloud: PointCloud) -> np.ndarray:
        """Labels (N,) uint8 in {1 LZ, 2 non-LZ} for every point of `cloud`."""
        check_cloud(cloud)
        inputs = self.prepare(cloud)
        return self.finish(self.forward(inputs), inputs, cloud)

    def scores(self, outputs: Any, inputs: dict[str, Any], cloud: PointCloud) -> np.ndarray | None:
        """(N,) float32 LZ score in [0, 1] per point from `forward`'s outputs, or None: no score.

        A method that overrides it should make `score > 0.5` agree with `finish`'s label LZ (docs/contracts.md).
        Only `predict_scores` calls it, so `predict` and the timed path never pay for it.
        """
        return None

    def predict_scores(self, cloud: PointCloud) -> tuple[np.ndarray, np.ndarray]:
        """(labels (N,) uint8, scores (N,) float32 P(LZ) in [0, 1]) from one pass through the stages.

        The labels are exactly `predict(cloud)`'s. The scores are the method's `scores` hook; where
        that gives None (the default) they come from the labels: 1.0 LZ, 0.0 otherwise.
        """
        check_cloud(cloud)
        inputs = self.prepare(cloud)
        outputs = self.forward(inputs)
        labels = self.finish(outputs, inputs, cloud)
        return labels, self.lz_scores(outputs, inputs, cloud, labels)

    def lz_scores(self, outputs: Any, inputs: dict[str, Any], cloud: PointCloud, labels: np.ndarray) -> np.ndarray:
        """(N,) float32 P(LZ) from one pass's outputs and labels: `scores`, else 1.0 LZ / 0.0 otherwise.

        The runner calls it on the timed pass's outputs (after the timer), `predict_scores` on its own.
        """
        scores = self.scores(outputs, inputs, cloud)
        if scores is None:
            return (np.asarray(labels) == LZ).astype(np.float32)
        scores = np.asarray(scores, np.float32)
        if scores.shape != np.shape(labels):
            raise DataError(None, f"{self.name} scores have shape {scores.shape}, its labels {np.shape(labels)}")
        return scores

    # ---- deployment --------------------------------------------------------------------------
    def network(self):
        """The inference network (torch.nn.Module, auxiliary heads off), or None for heuristics."""
        return None

    def network_inputs(self, inputs: dict[str, Any]) -> tuple[np.ndarray, ...]:
        raise NotImplementedError(f"{self.name} has no network to hand to a backend")

    # ---- checkpoints -------------------------------------------------------------------------
    @abstractmethod
    def state_dict(self) -> dict[str, Any]: ...

    @abstractmethod
    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def check_cloud(cloud: PointCloud, source: str | None = None) -> None:
    if len(cloud) == 0:
        raise DataError(source, "empty point cloud: nothing to label")
    cloud.validate(source)


def check_training_clouds(clouds: Sequence[PointCloud], what: str) -> list[PointCloud]:
    """The clouds as a list, after checking each is non-empty, finite and labelled 0/1/2.

    `what` names them in errors ("training crop", "val scan").
    """
    clouds = list(clouds)
    if not clouds:
        raise DataError(None, f"no {what}s")
    for i, c in enumerate(clouds):
        if c.labels is None:
            raise DataError(None, f"{what} {i} has no labels")
        if len(c) == 0:
            raise DataError(None, f"{what} {i} is empty")
        c.validate(f"{what} {i}")
        if c.labels.max(initial=0) > NON_LZ:
            raise DataError(None, f"{what} {i} has labels outside 0/1/2")
    return clouds


def evenly_spaced(items: list, n: int | None) -> list:
    """At most `n` items, evenly spaced over the list (n None: all)."""
    if n is None or len(items) <= n:
        return items
    pick = np.linspace(0, len(items) - 1, int(n)).round().astype(int)
    return [items[i] for i in pick]
