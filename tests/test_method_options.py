"""The typed option mechanism of lzbench.method: merge order, validation, serialisation, every method."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, get_args, get_type_hints

import pytest

from lzbench.errors import LzbenchError, OptionError
from lzbench.method import Method, MethodOptions, option, resolve_options
from lzbench.registry import create_method, get_method_class, list_methods


@dataclass(frozen=True)
class ToyOptions(MethodOptions):
    width: float = 1.0
    epochs: int = 100
    mode: Literal["fast", "exact"] = "exact"
    limit: int | None = None
    weights: tuple[float, ...] = (1.0, 1.0)
    pair: tuple[int, int] = (1, 2)
    flag: bool = True
    cell: float = option(3.0, normalise=float)
    extra: dict[str, tuple[float, ...]] | None = option(None, omit_none=True)


TOY_SCALES: dict[str, dict[str, Any]] = {"smoke": {"width": 0.25, "epochs": 2}, "paper": {}}


def toy(scale: str = "smoke", **overrides: Any) -> ToyOptions:
    return resolve_options(ToyOptions, "toy", scale, TOY_SCALES, overrides)


# ---- merge order ------------------------------------------------------------------------------------
def test_defaults_then_scale_preset_then_user_overrides():
    assert (toy("paper").width, toy("paper").epochs) == (1.0, 100)  # defaults
    assert (toy("smoke").width, toy("smoke").epochs) == (0.25, 2)  # the preset over the defaults
    got = toy("smoke", width=0.5)
    assert (got.width, got.epochs, got.mode) == (0.5, 2, "exact")  # the user over the preset
    assert isinstance(got, ToyOptions) and dataclasses.is_dataclass(got)
    with pytest.raises(dataclasses.FrozenInstanceError):
        got.width = 2.0  # type: ignore[misc]


def test_merge_order_of_a_real_method():
    assert create_method("cenet-ortho", scale="paper").settings.width == 1.0
    assert create_method("cenet-ortho", scale="smoke").settings.width == 0.125
    m = create_method("cenet-ortho", scale="smoke", width=0.25)
    assert (m.settings.width, m.settings.size) == (0.25, 64)
    assert m.options == {"width": 0.25} and m.config()["width"] == 0.25


# ---- refusals ---------------------------------------------------------------------------------------
def test_unknown_option_names_the_method_and_lists_the_known_ones():
    with pytest.raises(OptionError) as info:
        toy(widht=0.5)
    err = info.value
    assert (err.method, err.option) == ("toy", "widht")
    assert set(err.allowed) == {f.name for f in dataclasses.fields(ToyOptions)}
    assert str(err).startswith("toy: option 'widht' is unknown; known options: cell, epochs, extra, flag,")
    with pytest.raises(OptionError, match="option 'a' is unknown \\(also unknown: 'b'\\)"):
        toy(b=1, a=2)
    assert isinstance(err, ValueError) and isinstance(err, LzbenchError)  # `lzbench train` catches ValueError


def test_a_value_outside_a_literal_lists_the_allowed_values():
    with pytest.raises(OptionError) as info:
        toy(mode="slow")
    assert info.value.option == "mode" and info.value.allowed == ("'fast'", "'exact'")
    assert str(info.value) == "toy: option 'mode' cannot be 'slow'; allowed: 'fast', 'exact'"
    with pytest.raises(OptionError, match="allowed: 'train', 'kitti', 'aerial'"):
        create_method("cenet-ortho", scale="smoke", normalisation="imagenet")


def test_a_wrong_type_says_the_expected_type():
    with pytest.raises(OptionError, match="^toy: option 'width' must be a number, got 'wide' \\(str\\)$"):
        toy(width="wide")
    with pytest.raises(OptionError, match="option 'epochs' must be an int, got 2.5"):
        toy(epochs=2.5)
    with pytest.raises(OptionError, match="option 'epochs' must be an int, got True"):
        toy(epochs=True)  # a bool is not a count
    with pytest.raises(OptionError, match="option 'flag' must be a bool, got 1"):
        toy(flag=1)
    with pytest.raises(OptionError, match="option 'limit' must be an int or None"):
        toy(limit="all")
    with pytest.raises(OptionError, match="option 'weights' must be a list of numbers"):
        toy(weights=(1.0, "x"))
    with pytest.raises(OptionError, match="option 'pair' must be a list of 2"):
        toy(pair=(1, 2, 3))
    with pytest.raises(OptionError, match="option 'extra' must be a dict of strings to lists of numbers"):
        toy(extra={"a": 1})


def test_accepted_values_are_kept_as_given_unless_normalised():
    got = toy(width=2, weights=[1, 0.5], pair=[3, 4], limit=None, cell=4, extra={"a": [1, 2]})
    assert got.width == 2 and type(got.width) is int  # an int for a float: kept, so config() keys stay the same
    assert got.weights == [1, 0.5] and got.pair == [3, 4]  # lists where tuples are declared
    assert got.cell == 4.0 and type(got.cell) is float  # normalised
    assert toy().as_dict()["weights"] == [1.0, 1.0]  # JSON-able: tuples as lists


def test_unknown_scale_and_bad_scale_presets_are_refused():
    with pytest.raises(OptionError, match="^toy: option 'scale' cannot be 'quick'; allowed: 'smoke', 'paper'$"):
        toy("quick")
    with pytest.raises(OptionError, match="option 'epoch' is unknown \\(set by scale preset 'smoke'\\)"):
        resolve_options(ToyOptions, "toy", "smoke", {"smoke": {"epoch": 2}}, {})


def test_omit_none_leaves_unset_options_out_of_the_dict():
    assert "extra" not in toy().as_dict()
    assert toy(extra={"a": (1.0,)}).as_dict()["extra"] == {"a": (1.0,)}
    assert list(toy().as_dict()) == [f.name for f in dataclasses.fields(ToyOptions) if f.name != "extra"]


def test_complete_fills_derived_options_and_checks_combinations():
    @dataclass(frozen=True)
    class Derived(MethodOptions):
        lo: int = 1
        hi: int | None = None  # None: lo + 1

        def complete(self, method: str) -> Derived:
            if self.hi is not None and self.hi < self.lo:
                raise OptionError(method, "hi", f"is {self.hi}, below lo {self.lo}")
            return self if self.hi is not None else dataclasses.replace(self, hi=self.lo + 1)

    assert resolve_options(Derived, "d", "s", {"s": {}}, {"lo": 4}).hi == 5
    with pytest.raises(OptionError, match="d: option 'hi' is 2, below lo 4"):
        resolve_options(Derived, "d", "s", {"s": {}}, {"lo": 4, "hi": 2})


def test_a_method_without_typed_options_takes_them_unchecked():
    class Untyped(Method):
        name: ClassVar[str] = "untyped"

        def fit(self, train, val, *, progress=True, workdir=None):
            return {}

        def prepare(self, cloud):
            return {}

        def forward(self, inputs):
            return None

        def finish(self, outputs, inputs, cloud):
            raise NotImplementedError

        def state_dict(self):
            return {}

        def load_state_dict(self, state):
            pass

    m = Untyped(scale="anything", anything=1)
    assert m.config() == {"method": "untyped", "scale": "anything", "seed": 0, "anything": 1}


# ---- every registered method ------------------------------------------------------------------------
@pytest.mark.parametrize("scale", ["smoke", "quick", "paper"])
@pytest.mark.parametrize("name", list_methods())
def test_every_method_config_is_json_and_holds_every_option(name: str, scale: str):
    cls = get_method_class(name)
    if cls.Options is MethodOptions:
        pytest.skip(f"{name} has no typed options")
    method = create_method(name, scale=scale, seed=0)
    config = method.config()
    assert json.loads(json.dumps(config)) == config  # JSON-able as it is: no default= needed
    assert isinstance(method.settings, cls.Options)
    for f in dataclasses.fields(cls.Options):
        if f.metadata.get("omit_none") and getattr(method.settings, f.name) is None:
            assert f.name not in config
        else:
            assert f.name in config, f"{name}: option {f.name} missing from config()"
    assert config == {"method": name, "scale": scale, "seed": 0, **method.settings.as_dict()}
    assert set(cls.SCALES) == {"smoke", "quick", "paper"}


@pytest.mark.parametrize("name", list_methods())
def test_every_method_refuses_unknown_options_with_one_error(name: str):
    if get_method_class(name).Options is MethodOptions:
        pytest.skip(f"{name} has no typed options")
    with pytest.raises(OptionError) as info:
        create_method(name, scale="smoke", no_such_option=1)
    assert info.value.method == name and "no_such_option" in str(info.value)


def _literal(options_cls: type, field: str) -> tuple[Any, ...]:
    return get_args(get_type_hints(options_cls)[field])


def test_literals_match_the_names_their_sources_accept():
    from lzbench.methods.cenet import CENetOrthoOptions, CENetSphericalOptions
    from lzbench.methods.convpoint import ConvPointOptions
    from lzbench.methods.fidnet import FiDNetOptions
    from lzbench.methods.scherer import FIT_SUCCESS, RESIDUALS, TUNE_METRICS, SchererOptions

    from lzbench.nn.blocks import ACTIVATIONS
    from lzbench.nn.ptconv import KNN_BACKENDS, SAMPLERS
    from lzbench.nn.trainer import OPTIMIZERS, SELECT_ON
    from lzbench.pipeline.ortho import SCALES as ORTHO_SCALES
    from lzbench.pipeline.ortho import WINNERS
    from lzbench.pipeline.spherical import FALLBACKS, SENSOR_FOV

    for cls in (CENetOrthoOptions, CENetSphericalOptions, FiDNetOptions):
        assert set(_literal(cls, "activation")) == set(ACTIVATIONS)
        assert set(_literal(cls, "select_on")) == set(SELECT_ON)
    for cls in (CENetSphericalOptions, FiDNetOptions):
        assert set(_literal(cls, "sensor")) == set(SENSOR_FOV)
    assert set(_literal(CENetOrthoOptions, "optimizer")) == set(OPTIMIZERS)
    assert set(_literal(CENetOrthoOptions, "fallback")) == set(FALLBACKS)
    assert set(_literal(CENetOrthoOptions, "winner")) == set(WINNERS)
    assert set(_literal(CENetOrthoOptions, "ortho_scale")) == set(ORTHO_SCALES)
    assert set(_literal(ConvPointOptions, "sampler")) == set(SAMPLERS)
    assert set(_literal(ConvPointOptions, "knn_backend")) == set(KNN_BACKENDS)
    assert set(_literal(SchererOptions, "residual")) == set(RESIDUALS)
    assert set(_literal(SchererOptions, "fit_success")) == set(FIT_SUCCESS)
    assert set(_literal(SchererOptions, "tune_metric")) == set(TUNE_METRICS)
