"""PyTorch backends: eager fp32 (the paper's "unoptimised" column) and an optimised bf16 CPU path.

`cpu-bf16` is the CPU counterpart of TensorRT's reduced precision: on an AVX-512-BF16 / AMX CPU
oneDNN runs bf16 convolutions several times faster than fp32. On a private copy of the network (the
fp32 module the runner hands to the next backend stays untouched) it

1. folds every BatchNorm2d into the convolution that feeds it (`fold_batchnorm`, exact in fp32 up to
   rounding, checked numerically on the example frame; a fold that would change the output is undone),
2. casts the weights to bf16 once (no per-call autocast casts) and stores them channels-last,
3. traces and freezes the network with TorchScript (`torch.jit.freeze`) and, with `onednn_graph`
   (default), lets the oneDNN Graph fuser (`torch.jit.enable_onednn_fusion`) compile the frozen
   graph into fused partitions (convolution + bias + Hardswish + residual add): on this AMX CPU a
   300 x 300 reference-width frame took 1.08-1.09 s instead of 1.19-1.25 s without it (2 threads,
   best of 3-8 frames, docs/perf/cenet-backends.md). The fuser is switched on only while the graph is traced and warmed
   up, and restored afterwards: the fused plan stays with the frozen module. A network TorchScript
   cannot trace runs eagerly instead,
4. feeds channels-last bf16 input under `inference_mode` and returns fp32 logits.

`mode="autocast"` keeps the older bf16 autocast path (fp32 weights, per-op casts) for comparison;
`mode="compile"` uses torch.compile (Inductor with freezing: oneDNN convolutions with fused
activation / add post-ops, C++ elementwise kernels) instead of TorchScript; it needs a C++
compiler and takes minutes to compile, so it is opt-in, and falls back to the frozen path on failure.
"""

from __future__ import annotations

import copy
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

    def __init__(
        self, threads: int | None = None, device: str = "cpu", mode: str = "frozen", onednn_graph: bool = True
    ):
        super().__init__(threads, device)
        if mode not in ("frozen", "eager", "autocast", "compile"):
            raise ValueError(f"unknown cpu-bf16 mode {mode!r}; known: frozen, eager, autocast, compile")
        self.mode = mode
        self.onednn_graph = bool(onednn_graph) and not device.startswith("cuda")
        self.fusion_groups = 0
        self.folded: list[str] = []
        self.fold_error: float | None = None
        self.scripted = False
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
        net = net.to(torch.bfloat16).to(memory_format=torch.channels_last)
        for p in net.parameters():
            p.requires_grad_(False)
        self.network = net
        if self.mode == "compile":
            self.network = self._compile(net, example)
        if self.mode == "frozen" or (self.mode == "compile" and not self.compiled):
            self.network = self._freeze(net, example)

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
        try:
            torch.jit.enable_onednn_fusion(self.onednn_graph)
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
            warnings.warn(
                f"cpu-bf16: TorchScript freeze failed ({type(exc).__name__}); running eagerly",
                RuntimeWarning,
                stacklevel=3,
            )
            return net
        finally:
            torch.jit.enable_onednn_fusion(fuser_was)  # global switch: leave it as we found it
        self.scripted = True
        return frozen

    def _tensors(self, inputs: tuple[np.ndarray, ...]) -> list[Any]:
        torch = self._torch
        out = []
        for a in inputs:
            t = torch.from_numpy(np.ascontiguousarray(a)).to(self.device)
            if self.mode != "autocast" and t.is_floating_point():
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
            d["mode"] = f"BatchNorm folded, bf16 weights, channels_last, {how}, inference_mode"
            d["batchnorm_folded"] = len(self.folded)
            d["fold_rel_error_fp32"] = self.fold_error
            d["onednn_fusion_groups"] = self.fusion_groups
        return d
