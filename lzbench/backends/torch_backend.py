"""PyTorch backends: eager fp32 (the paper's "unoptimised" column) and an optimised bf16 CPU path.

`cpu-bf16` is the CPU counterpart of TensorRT's reduced precision: on an AVX-512-BF16 / AMX CPU
oneDNN runs bf16 convolutions several times faster than fp32. On a private copy of the network (the
fp32 module the runner hands to the next backend stays untouched) it

1. folds every BatchNorm2d into the convolution that feeds it (`fold_batchnorm`, exact in fp32 up to
   rounding, checked numerically on the example frame; a fold that would change the output is undone),
2. casts the weights to bf16 once (no per-call autocast casts) and stores them channels-last,
   except for the layers that stay fp32 (TensorRT's per-layer precision, AMP's fp32 list; issue 17):
   - `fp32_logits` (default): the layers that write the network output run in fp32 and return
     fp32 logits. Rounding the logits to bf16 ties or swaps close LZ / non-LZ scores: on
     cenet-spherical's quick holyrood crops this alone took the label agreement with eager fp32
     from 99.87 % to 99.91 %; feeding the input in fp32 and the first convolution in fp32 added
     nothing measurable (docs/perf/cenet-backends.md).
   - `keep_fp32`: more layers, by parts of their module names ("a|b").
   - `flip_budget` (default 0.001, the parity allowance itself): the sensitivity check. On the
     calibration frames (the runner's first `calibration_frames` training crops) the network with
     every other convolution / linear layer in bf16 is run eagerly against fp32 and the output
     positions whose argmax flips are counted; over the budget, each candidate (the input's cast
     too) is run alone in bf16 (on `probe_frames` frames) and the largest set of the least
     sensitive that stays within the budget runs bf16 (`ort_backend.select_int8`, the same
     search), the rest fp32. Without calibration frames only the rules apply; `flip_budget=None`
     turns the check off. At the default it keeps nothing more in any quick CENet / FiDNet cell
     measured (their calibration flips: 0.003-0.06 %) and catches a layer bf16 cannot represent
     (tests/test_backends.py); ort-int8's 0.0001 kept 24 of 41 (cenet-ortho) and 27 of 43 (fidnet)
     layers in fp32, the full-resolution ones among them, for parity those cells already had.
   A kept layer runs on its input cast to fp32 and writes fp32, up to the next bf16 layer, which
   casts on entry (`mixed_precision`); `describe()` lists the fp32 layers ("<input>": the input is
   fed fp32),
3. traces and freezes the network with TorchScript (`torch.jit.freeze`) and, with `onednn_graph`
   (default), lets the oneDNN Graph fuser (`torch.jit.enable_onednn_fusion`) compile the frozen
   graph into fused partitions (convolution + bias + Hardswish + residual add): on this AMX CPU a
   300 x 300 reference-width frame took 1.08-1.09 s instead of 1.19-1.25 s without it (2 threads,
   best of 3-8 frames, docs/perf/cenet-backends.md). The fuser is switched on only while the graph is traced and warmed
   up, and restored afterwards: the fused plan stays with the frozen module. A graph the fuser
   rejects (some fp32 regions of a mixed network) is frozen without it; a network TorchScript
   cannot trace runs eagerly instead,
4. feeds channels-last bf16 (or fp32) input under `inference_mode` and returns fp32 logits.

`mode="autocast"` keeps the older bf16 autocast path (fp32 weights, per-op casts) for comparison;
`mode="compile"` uses torch.compile (Inductor with freezing: oneDNN convolutions with fused
activation / add post-ops, C++ elementwise kernels) instead of TorchScript; it needs a C++
compiler and takes minutes to compile, so it is opt-in, and falls back to the frozen path on failure.
"""

from __future__ import annotations

import copy
import functools
import time
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from lzbench.backends.base import Backend


def _first(out: Any) -> Any:
    # Networks without auxiliary heads return one tensor; tolerate (main, aux...) all the same.
    return out[0] if isinstance(out, (tuple, list)) else out


def _fuse_conv_bn(conv: Any, bn: Any) -> None:
    """Fold `bn` (eval statistics) into `conv`'s weight and bias, in place, computed in float64."""
    import torch

    with torch.no_grad():
        w = conv.weight.detach().double()
        mean, var = bn.running_mean.detach().double(), bn.running_var.detach().double()
        gamma = bn.weight.detach().double() if bn.weight is not None else torch.ones_like(mean)
        beta = bn.bias.detach().double() if bn.bias is not None else torch.zeros_like(mean)
        b = conv.bias.detach().double() if conv.bias is not None else torch.zeros_like(mean)
        scale = gamma / torch.sqrt(var + bn.eps)
        shape = [-1] + [1] * (w.dim() - 1)
        conv.weight.copy_((w * scale.reshape(shape)).to(conv.weight.dtype))
        new_bias = ((b - mean) * scale + beta).to(conv.weight.dtype)
        if conv.bias is None:
            conv.bias = torch.nn.Parameter(new_bias, requires_grad=False)
        else:
            conv.bias.copy_(new_bias)


def _foldable(conv: Any, bn: Any) -> bool:
    import torch

    return (
        isinstance(conv, torch.nn.Conv2d)
        and isinstance(bn, torch.nn.BatchNorm2d)
        and bn.track_running_stats
        and bn.running_mean is not None
        and conv.out_channels == bn.num_features
    )


def _bn_partner_names(name: str) -> list[str]:
    """Attribute names of the BatchNorm that by convention follows convolution `name`."""
    if name == "conv":
        return ["bn", "norm"]
    if name.startswith("conv") and name[4:].isdigit():
        return [f"bn{name[4:]}", f"norm{name[4:]}"]
    return []


def fold_batchnorm(network: Any) -> list[str]:
    """Fold BatchNorm2d into the preceding Conv2d, in place (eval mode); returns what was folded.

    Two patterns are recognised, so no tracing is needed: consecutive (Conv2d, BatchNorm2d) in an
    nn.Sequential, and attribute pairs of one module named conv/bn, convN/bnN (or norm, normN), as in
    `lzbench.nn.blocks` and torchvision. The folded BatchNorm becomes nn.Identity. The attribute
    convention assumes forward() applies the BatchNorm right after the convolution; callers check
    the result numerically (`TorchBf16Backend.load` does, against the unfolded network).
    """
    import torch

    folded: list[str] = []
    for prefix, module in list(network.named_modules()):
        children = dict(module.named_children())
        if isinstance(module, torch.nn.Sequential):
            names = list(children)
            for a, b in zip(names, names[1:]):
                if _foldable(children[a], children[b]):
                    _fuse_conv_bn(children[a], children[b])
                    setattr(module, b, torch.nn.Identity())
                    folded.append(f"{prefix}.{a}+{b}".lstrip("."))
            continue
        for name, child in children.items():
            for partner in _bn_partner_names(name):
                bn = children.get(partner)
                if bn is not None and _foldable(child, bn):
                    _fuse_conv_bn(child, bn)
                    setattr(module, partner, torch.nn.Identity())
                    folded.append(f"{prefix}.{name}+{partner}".lstrip("."))
                    break
    return folded


INPUT = "<input>"  # the network input's cast, beside the layer names, among what may stay fp32
LAYER_TYPES = ("Conv1d", "Conv2d", "Conv3d", "ConvTranspose2d", "Linear")  # what mixed precision places


@functools.cache
def _cast_class() -> type:
    import torch

    class PrecisionCast(torch.nn.Module):
        """`module` run on its input cast to `dtype` (the dtype of its weights)."""

        def __init__(self, module: Any, dtype: Any):
            super().__init__()
            self.module, self.dtype = module, dtype
            self.saw: set[Any] = set()  # input dtypes seen in eager calls (mixed_precision's probe)

        def forward(self, x: Any) -> Any:
            if not torch.jit.is_tracing():
                self.saw.add(x.dtype)
            return self.module(x.to(self.dtype))

    return PrecisionCast


def network_layers(network: Any, example: Sequence[Any]) -> tuple[list[str], list[str], list[str]]:
    """(layers, readers, writers) of `network`: the names of its convolution and linear layers in the
    order one forward pass of `example` (tensors) calls them, those that read a network input itself,
    and those whose output is the network output (found with forward hooks)."""
    import torch

    kinds = tuple(getattr(torch.nn, k) for k in LAYER_TYPES)
    called: list[str] = []
    readers: list[str] = []
    outputs: dict[str, Any] = {}  # the outputs themselves, kept alive so that no id is reused
    inputs = {id(t) for t in example}
    hooks = []
    for name, m in network.named_modules():
        if isinstance(m, kinds):

            def hook(mod: Any, args: Any, out: Any, name: str = name) -> None:
                called.append(name)
                if args and id(args[0]) in inputs:
                    readers.append(name)
                outputs[name] = out

            hooks.append(m.register_forward_hook(hook))
    try:
        with torch.inference_mode():
            out = network(*example)
    finally:
        for h in hooks:
            h.remove()
    results = {id(o) for o in (out if isinstance(out, (tuple, list)) else (out,))}
    layers = list(dict.fromkeys(called))
    return layers, list(dict.fromkeys(readers)), [n for n in layers if id(outputs[n]) in results]


def mixed_precision(network: Any, fp32: Sequence[str], example: Sequence[Any], dtype: Any) -> Any:
    """A copy of fp32 `network` in `dtype` but for the layers named in `fp32`, which keep their fp32
    weights, run on their input cast to fp32 and write fp32, so the operations after them run in
    fp32 up to the next layer in `dtype`, which casts its input on entry (a kept last layer returns
    fp32 logits). With INPUT in `fp32` the network is meant to be fed fp32 input, else `dtype`
    input. Which `dtype` layers are handed fp32 is found on one eager pass of `example` (fp32
    tensors; a corner of a frame will do); the others run unwrapped."""
    import torch

    wrap = _cast_class()
    low = copy.deepcopy(network).to(dtype)
    keep = set(fp32) - {INPUT}
    inside = tuple(f"{k}." for k in keep)
    # every other module with weights of its own: cast-on-entry where fp32 reaches it, else unwrapped
    probed = [
        n
        for n, m in low.named_modules()
        if n and n not in keep and not n.startswith(inside) and any(True for _ in m.parameters(recurse=False))
    ]
    for name in keep:
        low.set_submodule(name, wrap(copy.deepcopy(network.get_submodule(name)).float(), torch.float32))
    for name in probed:
        low.set_submodule(name, wrap(low.get_submodule(name), dtype))
    feed = [t if INPUT in fp32 or not t.is_floating_point() else t.to(dtype) for t in example]
    with torch.inference_mode():
        low(*feed)
    for name in probed:
        cast = low.get_submodule(name)
        if cast.saw <= {dtype}:
            low.set_submodule(name, cast.module)
    return low


# CPU flags with bf16 arithmetic in hardware; without them oneDNN emulates bf16 on AVX-512 at a
# fraction of the fp32 rate (docs/perf/bf16-gemm.md: bf16 GEMM 4-5x slower than fp32 on such a host)
BF16_FLAGS = ("avx512_bf16", "amx_bf16")


def native_bf16() -> bool | None:
    """Whether this CPU computes bf16 in hardware (None: its flags cannot be read, e.g. not Linux)."""
    from lzbench.envinfo import cpu_flags

    flags = cpu_flags()
    if not flags:
        return None
    return any(f in flags for f in BF16_FLAGS)


class TorchBackend(Backend):
    """Eager fp32 under inference_mode: the reference every other backend is checked against."""

    name = "torch"
    precision = "fp32"

    def load(
        self, network: Any, example: tuple[np.ndarray, ...], calibration: Sequence[tuple[np.ndarray, ...]] = ()
    ) -> None:
        import torch

        self._torch = torch
        if self.threads:
            torch.set_num_threads(int(self.threads))
        self.network = network.eval().to(self.device)

    def _tensors(self, inputs: tuple[np.ndarray, ...]) -> list[Any]:
        torch = self._torch
        return [torch.from_numpy(np.ascontiguousarray(a)).to(self.device) for a in inputs]

    def predict(self, inputs: tuple[np.ndarray, ...]) -> np.ndarray:
        with self._torch.inference_mode():
            out = _first(self.network(*self._tensors(inputs)))
            return out.float().cpu().numpy()

    def synchronize(self) -> None:
        if self.device.startswith("cuda"):
            self._torch.cuda.synchronize()

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d["torch_threads"] = int(self._torch.get_num_threads()) if hasattr(self, "_torch") else None
        d["mode"] = "eager, inference_mode"
        return d


class TorchBf16Backend(TorchBackend):
    """BatchNorm folded, bf16 weights, channels-last, TorchScript-frozen (CPU; CUDA runs the same)."""

    name = "cpu-bf16"
    precision = "bf16"
    # relative max-abs tolerance of the fp32 fold check (rounding only; a wrong fold is O(1))
    FOLD_RTOL = 1e-3
    FOLD_CHECK_PX = 96  # edge of the corner of the example frame the fold is checked on

    # training frames the sensitivity check counts flips on (the runner prepares them for `load`)
    calibration_frames = 8

    def __init__(
        self,
        threads: int | None = None,
        device: str = "cpu",
        mode: str = "frozen",
        onednn_graph: bool = True,
        fp32_logits: bool = True,
        keep_fp32: str | Sequence[str] = (),
        flip_budget: float | str | None = 0.001,
        probe_frames: int = 4,
    ):
        super().__init__(threads, device)
        if mode not in ("frozen", "eager", "autocast", "compile"):
            raise ValueError(f"unknown cpu-bf16 mode {mode!r}; known: frozen, eager, autocast, compile")
        if isinstance(flip_budget, str):  # from the command line: "none" turns the check off
            flip_budget = None if flip_budget.lower() in ("none", "off") else float(flip_budget)
        if flip_budget is not None and not 0 <= float(flip_budget) < 1:
            raise ValueError(f"cpu-bf16 flip_budget is {flip_budget}, not a fraction in [0, 1)")
        if int(probe_frames) < 1:
            raise ValueError(f"cpu-bf16 probe_frames is {probe_frames}, not >= 1")
        self.flip_budget = None if flip_budget is None else float(flip_budget)
        self.probe_frames = int(probe_frames)
        self.fp32_logits = bool(fp32_logits)
        # more layers to keep fp32: parts of their module names ("a|b" in a string)
        self.keep_fp32 = [k for k in (keep_fp32.split("|") if isinstance(keep_fp32, str) else keep_fp32) if k]
        self.fp32_layers: list[str] = []  # what runs in fp32 (INPUT: the input is not cast)
        self.layers = 0
        self.sensitivity: dict[str, Any] = {}
        self.sensitivity_seconds = 0.0  # how long the check took at load
        self.mode = mode
        self.onednn_graph = bool(onednn_graph) and not device.startswith("cuda")
        self.fusion_groups = 0
        self.folded: list[str] = []
        self.fold_error: float | None = None
        self.scripted = False
        self.fuser_failed = False  # the oneDNN Graph fuser rejected the graph: frozen without it
        self.compiled = False

    def load(
        self, network: Any, example: tuple[np.ndarray, ...], calibration: Sequence[tuple[np.ndarray, ...]] = ()
    ) -> None:
        import torch

        self._torch = torch
        if self.threads:
            torch.set_num_threads(int(self.threads))
        self._device_type = "cuda" if self.device.startswith("cuda") else "cpu"
        if self._device_type == "cpu" and native_bf16() is False:
            warnings.warn(
                "cpu-bf16: this CPU has no bf16 arithmetic (no avx512_bf16 / amx_bf16): bf16 is emulated "
                "and usually slower than fp32 here; the figures of this backend say so in backend_info",
                RuntimeWarning,
                stacklevel=2,
            )
        net = copy.deepcopy(network).eval().to(self.device)
        if self.mode == "autocast":
            self.network = net.to(memory_format=torch.channels_last)
            return
        net = self._fold_checked(net, example)
        net = self._mixed(net, example, list(calibration))
        for p in net.parameters():
            p.requires_grad_(False)
        self.network = net
        if self.mode == "compile":
            self.network = self._compile(net, example)
        if self.mode == "frozen" or (self.mode == "compile" and not self.compiled):
            self.network = self._freeze(net, example)

    def _mixed(self, net: Any, example: tuple[np.ndarray, ...], calibration: list[tuple[np.ndarray, ...]]) -> Any:
        """`net` (fp32, folded) in bf16, channels-last, but for the layers the rules and the sensitivity
        check keep in fp32 (class doc); sets `fp32_layers` and `sensitivity`."""
        torch = self._torch
        full = [torch.from_numpy(np.ascontiguousarray(a)).to(self.device) for a in example]
        corner = [t[..., : self.FOLD_CHECK_PX, : self.FOLD_CHECK_PX] if t.dim() == 4 else t for t in full]
        try:
            layers, _, writers = network_layers(net, corner)
            probe = corner
        except Exception:  # noqa: BLE001 - a network tied to its input shape: the full frame
            layers, _, writers = network_layers(net, full)
            probe = full
        self.layers = len(layers)
        rule = list(writers) if self.fp32_logits else []
        rule += [n for n in layers if any(k in n for k in self.keep_fp32)]
        rule = list(dict.fromkeys(rule))
        self.fp32_layers, self.sensitivity = rule, {}
        if self.flip_budget is not None and calibration:
            self.fp32_layers = rule + self._sensitivity_check(net, layers, rule, probe, calibration)
        order = {n: i for i, n in enumerate([INPUT, *layers])}
        self.fp32_layers.sort(key=order.__getitem__)
        low = mixed_precision(net, self.fp32_layers, probe, torch.bfloat16)
        return low.to(memory_format=torch.channels_last)

    def _sensitivity_check(
        self,
        net: Any,
        layers: list[str],
        rule: list[str],
        probe: list[Any],
        frames: list[tuple[np.ndarray, ...]],
    ) -> list[str]:
        """The layers (beyond `rule`) to keep in fp32 so that the bf16 network flips at most
        `flip_budget` of the output positions' argmax on `frames` (class doc); what it measured goes
        to `sensitivity`."""
        from lzbench.backends.ort_backend import flip_fraction, select_int8, sensitivity_record

        torch = self._torch
        t0 = time.perf_counter()
        feeds = [[torch.from_numpy(np.ascontiguousarray(a)).to(self.device) for a in f] for f in frames]
        with torch.inference_mode():
            ref = [_first(net(*f)).float().cpu().numpy() for f in feeds]
        candidates = [n for n in [INPUT, *layers] if n not in rule]
        names = [INPUT, *layers]
        flips: dict[tuple[frozenset[str], int], float] = {}

        def flips_of(low: Sequence[str], n: int = len(feeds)) -> float:
            """Mean flipped share over the first `n` frames with the layers `low` in bf16."""
            key = (frozenset(low), n)
            if key not in flips:
                fp32 = [c for c in names if c not in key[0]]
                mixed = mixed_precision(net, fp32, probe, torch.bfloat16)
                mixed = mixed.to(memory_format=torch.channels_last)
                cast = torch.float32 if INPUT in fp32 else torch.bfloat16
                with torch.inference_mode():
                    outs = [
                        _first(mixed(*(t.to(cast) if t.is_floating_point() else t for t in f))).float().cpu().numpy()
                        for f in feeds[:n]
                    ]
                flips[key] = float(np.mean([flip_fraction(o, r) for o, r in zip(outs, ref)]))
            return flips[key]

        budget = float(self.flip_budget or 0.0)
        probes = min(self.probe_frames, len(feeds))
        chosen, single = select_int8(candidates, flips_of, budget, lambda c: flips_of([c], probes))
        kept = [c for c in candidates if c not in chosen]
        self.sensitivity = sensitivity_record(
            budget, len(feeds), candidates, chosen, kept, flips_of, probes, lambda: len(flips)
        )
        # not in backend_info: a record must not change with the machine's load (shards, --resume)
        self.sensitivity_seconds = round(time.perf_counter() - t0, 2)
        return kept

    def _compile(self, net: Any, example_inputs: tuple[np.ndarray, ...]) -> Any:
        torch = self._torch
        args = tuple(self._tensors(example_inputs))
        try:
            import torch._inductor.config as inductor_config

            inductor_config.freezing = True
            if self.threads:
                inductor_config.cpp.threads = int(self.threads)
            compiled = torch.compile(net, dynamic=False)
            with torch.no_grad():
                compiled(*args)
        except Exception as exc:  # noqa: BLE001 - no compiler, unsupported op: the frozen path still works
            warnings.warn(
                f"cpu-bf16: torch.compile failed ({type(exc).__name__}); using TorchScript",
                RuntimeWarning,
                stacklevel=3,
            )
            return net
        self.compiled = True
        return compiled

    def _fold_checked(self, net: Any, example_inputs: tuple[np.ndarray, ...]) -> Any:
        """`net` with BatchNorm folded if that keeps its fp32 output on the example, else `net`."""
        torch = self._torch
        candidate = copy.deepcopy(net)
        folded = fold_batchnorm(candidate)
        if not folded:
            return net
        full = [torch.from_numpy(np.ascontiguousarray(a)).to(self.device) for a in example_inputs]
        # a fully convolutional net checks as well on a corner of the frame, at a fraction of the cost
        corner = [t[..., : self.FOLD_CHECK_PX, : self.FOLD_CHECK_PX] if t.dim() == 4 else t for t in full]
        with torch.inference_mode():
            try:
                ref, out = _first(net(*corner)).float(), _first(candidate(*corner)).float()
            except Exception:  # noqa: BLE001 - a network tied to its input shape: check the full frame
                ref, out = _first(net(*full)).float(), _first(candidate(*full)).float()
        err = float((out - ref).abs().max() / ref.abs().max().clamp_min(1e-12))
        if err <= self.FOLD_RTOL:
            self.folded, self.fold_error = folded, err
            return candidate
        warnings.warn(
            f"cpu-bf16: BatchNorm folding changed the output (rel. error {err:.2e}); running the unfolded network",
            RuntimeWarning,
            stacklevel=3,
        )
        return net

    def _freeze(self, net: Any, example_inputs: tuple[np.ndarray, ...]) -> Any:
        torch = self._torch
        args = tuple(self._tensors(example_inputs))
        fuser_was = torch.jit.onednn_fusion_enabled()
        error: Exception | None = None
        # the oneDNN Graph fuser rejects some graphs (e.g. an fp32 region inside a bf16 one): the
        # frozen graph without it is the fallback, and eager the last one
        for fuse in dict.fromkeys([self.onednn_graph, False]):
            try:
                torch.jit.enable_onednn_fusion(fuse)
                with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    frozen = torch.jit.freeze(torch.jit.trace(net, args, check_trace=False))
                with torch.inference_mode():
                    frozen(*args)  # the first calls profile the graph and run the fusion passes
                    frozen(*args)
                    frozen(*args)
                graph = torch.jit.last_executed_optimized_graph()
                self.fusion_groups = str(graph).count("prim::oneDNNFusionGroup") if graph is not None else 0
            except Exception as exc:  # noqa: BLE001 - TorchScript cannot trace everything; eager still works
                error = exc
                continue
            finally:
                torch.jit.enable_onednn_fusion(fuser_was)  # global switch: leave it as we found it
            self.fuser_failed = self.onednn_graph and not fuse
            self.scripted = True
            return frozen
        warnings.warn(
            f"cpu-bf16: TorchScript freeze failed ({type(error).__name__}); running eagerly",
            RuntimeWarning,
            stacklevel=3,
        )
        return net

    def _tensors(self, inputs: tuple[np.ndarray, ...]) -> list[Any]:
        torch = self._torch
        out = []
        for a in inputs:
            t = torch.from_numpy(np.ascontiguousarray(a)).to(self.device)
            if self.mode != "autocast" and t.is_floating_point() and INPUT not in self.fp32_layers:
                t = t.to(torch.bfloat16)
            out.append(t.contiguous(memory_format=torch.channels_last) if t.dim() == 4 else t)
        return out

    def predict(self, inputs: tuple[np.ndarray, ...]) -> np.ndarray:
        torch = self._torch
        if self.mode == "autocast":
            with torch.inference_mode(), torch.autocast(self._device_type, dtype=torch.bfloat16):
                out = _first(self.network(*self._tensors(inputs)))
        else:
            # no_grad, not inference_mode: Inductor's frozen graphs refuse inference tensors
            with torch.inference_mode(not self.compiled), torch.no_grad():
                out = _first(self.network(*self._tensors(inputs)))
        return out.float().contiguous().cpu().numpy()

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        if not self.device.startswith("cuda"):
            d["native_bf16"] = native_bf16()
        if self.mode == "autocast":
            d["mode"] = "autocast bf16, channels_last, inference_mode"
        else:
            how = (
                "torch.compile (Inductor, freezing)"
                if self.compiled
                else f"TorchScript trace + freeze, oneDNN Graph fusion ({self.fusion_groups} groups)"
                if self.scripted and self.fusion_groups
                else "TorchScript trace + freeze"
                if self.scripted
                else "eager"
            )
            kept = [n for n in self.fp32_layers if n != INPUT]
            fp32 = f" ({len(kept)} of {self.layers} layers fp32)" if kept else ""
            fp32 += ", fp32 input" if INPUT in self.fp32_layers else ""
            d["mode"] = f"BatchNorm folded, bf16 weights{fp32}, channels_last, {how}, inference_mode"
            d["batchnorm_folded"] = len(self.folded)
            d["fold_rel_error_fp32"] = self.fold_error
            d["onednn_fusion_groups"] = self.fusion_groups
            d["onednn_fusion_failed"] = self.fuser_failed
            d["layers"] = self.layers
            d["fp32_layers"] = list(self.fp32_layers)  # "<input>": the input is fed fp32, not cast
            if self.sensitivity:
                d["sensitivity"] = dict(self.sensitivity)
        return d
