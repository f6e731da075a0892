"""The chunked PtConv (lzbench.nn.ptconv_fused) against the whole-layer tensor version it replaces:
the same outputs within float32 rounding, the same gradients through its hand-written backward
(float32 against autograd, and torch.autograd.gradcheck in float64), across chunk borders."""

from __future__ import annotations

import pytest
import torch

from lzbench.nn import ptconv_fused
from lzbench.nn.ptconv import PtConv, knn
from lzbench.nn.ptconv_fused import PtConvFunction, offsets

torch.set_num_threads(1)

# (Cin, Cout, N input points, M output points, K): SegBig's kinds of layer, encoder and decoder
LAYERS = [(1, 16, 300, 300, 16), (16, 16, 300, 200, 16), (32, 16, 100, 300, 8), (32, 32, 16, 8, 4)]


def layer_case(cin: int, cout: int, n: int, m: int, k: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    pts = torch.rand((3, n, 3), generator=g) * torch.tensor([16.0, 16.0, 2.0])
    nxt = pts[:, :m] if m <= n else torch.rand((3, m, 3), generator=g) * torch.tensor([16.0, 16.0, 2.0])
    pts[:, n // 2 :] = pts[:, : n - n // 2]  # exact duplicates, as sampling with replacement gives
    conv = PtConv(cin, cout, impl="chunked")
    x = torch.randn((3, n, cin), generator=g)
    return conv, x, pts, knn(nxt, pts, k), nxt


def rel_err(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-30))


@pytest.fixture(params=[ptconv_fused.CHUNK_ROWS, 64], ids=["default-chunks", "many-chunks"])
def chunk_rows(request, monkeypatch):
    monkeypatch.setattr(ptconv_fused, "CHUNK_ROWS", request.param)
    return request.param


@pytest.mark.parametrize("layer", LAYERS, ids=lambda s: "x".join(map(str, s)))
def test_forward_and_gradients_equal_the_whole_layer_version(layer, chunk_rows):
    conv, x, pts, nbr, nxt = layer_case(*layer)
    x.requires_grad_(True)
    want = conv.reference_forward(x, pts, nbr, nxt)
    grad_out = torch.randn_like(want)
    want_grads = torch.autograd.grad(want, [x, *conv.parameters()], grad_out)
    got = conv(x, pts, nbr, nxt)
    got_grads = torch.autograd.grad(got, [x, *conv.parameters()], grad_out)
    assert got.shape == want.shape and rel_err(got, want) < 1e-5
    names = ["x", *(name for name, _ in conv.named_parameters())]
    for name, a, b in zip(names, got_grads, want_grads):
        assert rel_err(a, b) < 1e-4, name
    with torch.inference_mode():  # the no-gradient path: the same chunked forward
        assert rel_err(conv(x, pts, nbr, nxt), want.detach()) < 1e-5


@pytest.mark.parametrize("cin", [1, 3])
def test_hand_written_backward_passes_gradcheck(cin, monkeypatch):
    monkeypatch.setattr(ptconv_fused, "CHUNK_ROWS", 20)  # several chunks, a ragged last one
    conv, x, pts, nbr, nxt = layer_case(cin, 4, 12, 9, 4, seed=cin)
    conv = conv.double()
    flat, rel = offsets(pts.double(), nbr, nxt.double())
    params = tuple(p.detach().clone().requires_grad_(True) for p in conv.kernel_params(4))
    xs = x.double().reshape(-1, cin).requires_grad_(True)
    # nudge every pre-activation away from the ReLU kink, where finite differences are meaningless
    with torch.no_grad():
        params[1].add_(0.05)
    assert torch.autograd.gradcheck(lambda x_, *p: PtConvFunction.apply(x_, flat, rel, *p), (xs, *params), atol=1e-6)


def test_points_get_no_gradient_and_a_zero_neighbourhood_is_kept_finite():
    conv, x, pts, nbr, nxt = layer_case(16, 16, 50, 20, 4)
    pts = pts.clone()
    pts[0] = 1.0  # one cloud of identical points: every offset is 0, the normaliser 0 -> 1
    out = conv(x.requires_grad_(True), pts, nbr, pts[:, :20])
    out.sum().backward()
    assert torch.isfinite(out).all() and torch.isfinite(x.grad).all()
    assert torch.allclose(out, conv.reference_forward(x, pts, nbr, pts[:, :20]), rtol=1e-5, atol=1e-6)


def test_other_kernel_sizes_follow_the_mlp_widths():
    torch.manual_seed(1)
    conv = PtConv(5, 7, n_centers=8, impl="chunked")  # MLP 24 -> 16 -> 8 -> 8
    _, x, pts, nbr, nxt = layer_case(5, 7, 60, 30, 6)
    x.requires_grad_(True)
    want = conv.reference_forward(x, pts, nbr, nxt)
    (want_dx,) = torch.autograd.grad(want.sum(), [x])
    got = conv(x, pts, nbr, nxt)
    (got_dx,) = torch.autograd.grad(got.sum(), [x])
    assert rel_err(got, want) < 1e-5 and rel_err(got_dx, want_dx) < 1e-4
