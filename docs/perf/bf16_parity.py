"""Where cpu-bf16 loses label parity, and what keeping layers in fp32 buys (issue 17; cenet-backends.md).

    LZBENCH_CACHE=/tmp/lzc-c3 .venv/bin/python docs/perf/bf16_parity.py diagnose
    LZBENCH_CACHE=/tmp/lzc-c3 METHOD=cenet-ortho .venv/bin/python docs/perf/bf16_parity.py backends

Loads the quick checkpoint of METHOD (default cenet-spherical) on DATASET (default
holyrood-paradise-sim) from the cache (it never trains: a missing checkpoint is an error), and
compares labels on all validation crops (the method's own `finish`) with eager fp32.

"diagnose" runs eager (no TorchScript) mixed-precision copies of the BatchNorm-folded network:
every layer in bf16, then each of the input cast, the layers that read the input, the layers that
write the logits, and their union kept in fp32, then every layer alone in bf16 (the rest fp32);
per variant the label agreement and the logit error, and for the all-bf16 network the relative
error of every layer's output against fp32 (forward hooks), and how close the LZ / non-LZ logits
of the flipped points' pixels were in fp32.

"backends" loads `cpu-bf16` as the runner does (calibration: the first 8 training crops) with
every layer in bf16 (`fp32_logits=False, flip_budget=None`), with fp32 logits only (`flip_budget=None`)
and with the defaults (CHECK=0 leaves them out), prints what each
keeps in fp32, their label agreement and mIoU delta, and the network time of each per frame
(BUDGETS=a,b adds the defaults with those flip budgets),
interleaved with eager fp32 in one process (ROUNDS rounds over the crops; min and median ms).
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def setup() -> tuple[Any, list, list, list, list]:
    """The method with its cached checkpoint, prepared val inputs, their network inputs, the val
    items and the first 8 training crops' network inputs."""
    from lzbench.fsutil import cache_dir
    from lzbench.registry import create_dataset
    from lzbench.runner import FitRunner, PipelineSource, build_method
    from lzbench.scales import get_scale

    sc = get_scale("quick")
    ds = create_dataset(os.environ.get("DATASET", "holyrood-paradise-sim"), scale="quick", seed=0)
    built = build_method(os.environ.get("METHOD", "cenet-spherical"), ds, sc, 0)
    m = built.method
    src = PipelineSource()
    kind = type(m).input
    train, val = src.items(ds, kind, "train", sc, 0), src.items(ds, kind, "val", sc, 0)
    runner = FitRunner(cache_dir() / "checkpoints", progress=False)
    info = runner.run(built, [i.cloud for i in train], [])
    print(f"checkpoint {info['checkpoint']}: {'loaded' if info['cached'] else 'FITTED NOW'}", flush=True)
    inputs = [m.prepare(i.cloud) for i in val]
    feeds = [m.network_inputs(x) for x in inputs]
    calib = [m.network_inputs(m.prepare(i.cloud)) for i in train[:8]]
    return m, inputs, feeds, val, calib


def labels_of(m: Any, outs: list, inputs: list, val: list) -> list[np.ndarray]:
    return [m.finish(o, x, i.cloud) for o, x, i in zip(outs, inputs, val)]


def agreement(a: list[np.ndarray], b: list[np.ndarray]) -> float:
    return float(np.concatenate([x == y for x, y in zip(a, b)]).mean())


def miou(m: Any, labels: list[np.ndarray], val: list) -> float:
    from lzbench.metrics import ConfusionMatrix

    conf = ConfusionMatrix("strict")
    for p, i in zip(labels, val):
        conf.update(p, i.cloud.labels)
    return float(conf.compute()["miou"])


def _store(into: dict[str, Any], name: str) -> Any:
    def hook(_m: Any, _a: Any, out: Any) -> None:
        into[name] = out

    return hook


def diagnose() -> None:
    import torch

    from lzbench.backends.torch_backend import INPUT, fold_batchnorm, mixed_precision, network_layers

    m, inputs, feeds, val, _ = setup()
    net = m.network().eval()
    fold_batchnorm(net)
    bf = torch.bfloat16
    tens = [torch.from_numpy(f[0]) for f in feeds]
    layers, readers, writers = network_layers(net, [tens[0]])
    print(f"{len(layers)} layers; read the input: {readers}; write the output: {writers}", flush=True)
    with torch.inference_mode():
        ref_out = [net(t).numpy() for t in tens]
    ref = labels_of(m, ref_out, inputs, val)
    names = [INPUT, *layers]

    def run(fp32: list[str], hooks: bool = False) -> tuple[list[np.ndarray], dict[str, float]]:
        mixed = mixed_precision(net, fp32, [tens[0][..., :96, :96]], bf).to(memory_format=torch.channels_last)
        errs: dict[str, list[float]] = {}
        outs = []
        for t in tens:
            got: dict[str, torch.Tensor] = {}
            want: dict[str, torch.Tensor] = {}
            hs = []
            if hooks:
                for n in layers:
                    hs.append(net.get_submodule(n).register_forward_hook(_store(want, n)))
                    hs.append(mixed.get_submodule(n).register_forward_hook(_store(got, n)))
            with torch.inference_mode():
                x = t if INPUT in fp32 else t.to(bf)
                outs.append(mixed(x.contiguous(memory_format=torch.channels_last)).float().numpy())
                if hooks:
                    net(t)
            for h in hs:
                h.remove()
            for n in got:
                e = float((got[n].float() - want[n]).norm() / want[n].norm().clamp_min(1e-12))
                errs.setdefault(n, []).append(e)
        return outs, {n: float(np.mean(v)) for n, v in errs.items()}

    outs, errs = run([], hooks=True)
    lab = labels_of(m, outs, inputs, val)
    print(f"all bf16: agreement {agreement(lab, ref):.4%}", flush=True)
    print("relative L2 error of each layer's output (all bf16, mean over crops):")
    for n in layers:
        print(f"  {n:28s} {errs[n]:.2e}")
    # how close are the LZ / non-LZ logits of a pixel in fp32?
    gaps = np.concatenate([np.abs(o[0, 1] - o[0, 2]).ravel() for o in ref_out])
    print(
        f"|LZ - non-LZ| logit gap over pixels (fp32): median {np.median(gaps):.3f}, "
        f"share below 0.03: {np.mean(gaps < 0.03):.4%}"
    )
    variants = {
        "input fp32": [INPUT],
        "input + readers fp32": [INPUT, *readers],
        "writers fp32 (logits fp32)": list(writers),
        "writers + conv_1, conv_2 fp32": [*writers, *(n for n in layers if n.startswith(("conv_1", "conv_2")))],
        "writers + layer3, layer4 fp32": [*writers, *(n for n in layers if n.startswith(("layer3", "layer4")))],
        "ends: input + readers + writers fp32": [INPUT, *readers, *writers],
    }
    for label, fp32 in variants.items():
        outs, _ = run(fp32)
        lab = labels_of(m, outs, inputs, val)
        err = max(float(np.abs(o - r).max()) for o, r in zip(outs, ref_out))
        print(f"{label}: agreement {agreement(lab, ref):.4%}, max logit error {err:.3f}", flush=True)
    if os.environ.get("SINGLES", "1") == "1":
        print("each alone in bf16 (the rest fp32):")
        for n in names:
            outs, _ = run([c for c in names if c != n])
            print(f"  {n:28s} {agreement(labels_of(m, outs, inputs, val), ref):.4%}", flush=True)


def backends() -> None:
    import torch

    from lzbench.backends import create_backend

    torch.set_num_threads(int(os.environ.get("THREADS", "1")))
    m, inputs, feeds, val, calib = setup()
    net = m.network()
    eager = create_backend("torch", threads=int(os.environ.get("THREADS", "1")))
    eager.load(net, tuple(feeds[0]))
    ref_out = [eager.predict(tuple(f)) for f in feeds]
    ref = labels_of(m, ref_out, inputs, val)
    ref_miou = miou(m, ref, val)
    variants = {
        "cpu-bf16, all bf16": {"fp32_logits": False, "flip_budget": None},
        "cpu-bf16, fp32 logits": {"flip_budget": None},
        "cpu-bf16, defaults": {},
    }
    if os.environ.get("CHECK", "1") == "0":  # the defaults' sensitivity check takes a minute here
        del variants["cpu-bf16, defaults"]
    for budget in filter(None, os.environ.get("BUDGETS", "").split(",")):  # e.g. BUDGETS=0.00002
        variants[f"cpu-bf16, flip_budget {budget}"] = {"flip_budget": float(budget)}
    loaded: dict[str, Any] = {"torch": eager}
    for label, opts in variants.items():
        t = time.perf_counter()
        b = create_backend("cpu-bf16", threads=int(os.environ.get("THREADS", "1")), **opts)
        b.load(net, tuple(feeds[0]), calibration=calib)
        d = b.describe()
        lab = labels_of(m, [b.predict(tuple(f)) for f in feeds], inputs, val)
        print(
            f"{label}: load {time.perf_counter() - t:.1f} s, fp32 {d['fp32_layers']} of {d['layers']} layers, "
            f"sensitivity {d.get('sensitivity')}, fusion groups {d['onednn_fusion_groups']}\n"
            f"  agreement {agreement(lab, ref):.4%}, "
            f"mIoU delta {miou(m, lab, val) - ref_miou:+.4f}",
            flush=True,
        )
        loaded[label] = b
    times: dict[str, list[float]] = {k: [] for k in loaded}
    for _ in range(int(os.environ.get("ROUNDS", "2"))):
        for f in feeds:
            for k, b in loaded.items():
                t = time.perf_counter()
                b.predict(tuple(f))
                times[k].append(1000 * (time.perf_counter() - t))
    base = statistics.median(times["cpu-bf16, all bf16"])
    for k, v in times.items():
        med = statistics.median(v)
        print(f"{k:22s} network ms min {min(v):7.1f}  median {med:7.1f}  (median / all-bf16 {med / base:.3f})")


if __name__ == "__main__":
    {"diagnose": diagnose, "backends": backends}[sys.argv[1]]()
