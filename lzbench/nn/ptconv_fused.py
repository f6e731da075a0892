"""PtConv computed in chunks of output points, never materialising the whole layer's per-neighbour
activations (docs/perf/convpoint.md).

`lzbench.nn.ptconv.PtConv` is, per output point q with neighbours p_1..p_K and features f_k:

    r_k = (p_k - q) / max_k |p_k - q|          (normaliser without gradient)
    h_k = relu(W3 relu(W2 relu(A r_k + a) + b2) + b3)           (16 kernel weights per neighbour)
    g   = sum_k f_k h_k^T                      (Cin x 16)
    out = flatten(g) @ Wf                      (Wf: the weight (Cin, 16, Cout) flattened, divided by K)

Written as whole-layer tensor operations, each step writes a (B, M, K, 32) or (B, M, K, 16) tensor
of tens of megabytes, freshly allocated, so the CPU time goes to page faults and memory traffic
rather than arithmetic (a fresh 50 MB tensor costs about as much as a 32 -> 16 product over it).
Here the same operations run on chunks of about `CHUNK_ROWS` neighbour rows in buffers allocated
once per call and reused, never written fresh. `chunked_forward` is the forward pass (inference);
`PtConvFunction` is the autograd function for training: its forward keeps only the normalised offsets, and its
backward recomputes each chunk's activations and applies the hand-written chain rule (the same
gradients as autograd through the tensor version, tests/test_ptconv_fused.py). The points carry
no gradient (SegBig's inputs never do).
"""

from __future__ import annotations

from typing import Any

import torch

# neighbour rows per chunk: (rows x 32) float32 activations of 8 MB. 16k rows were as fast on one
# thread; with two, every operation is a parallel region whose threads meet at a barrier, and fewer,
# larger operations waste less of it (docs/perf/convpoint.md)
CHUNK_ROWS = 1 << 16


def offsets(pts: torch.Tensor, neighbours: torch.Tensor, next_pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(flat neighbour indices (B * M, K) into pts.reshape(-1, 3), normalised offsets (B * M, K, 3)).

    The offsets r_k of the module docstring: each neighbourhood divided by its largest distance
    (1 where that is 0), computed without gradient."""
    b, m, k = neighbours.shape
    n = pts.shape[1]
    with torch.no_grad():
        flat = (neighbours + (torch.arange(b, device=neighbours.device) * n).view(-1, 1, 1)).reshape(b * m, k)
        rel = pts.reshape(-1, pts.shape[-1]).index_select(0, flat.reshape(-1)).view(b * m, k, -1)
        rel -= next_pts.reshape(b * m, 1, -1)
        scale = rel.norm(dim=-1).amax(dim=1, keepdim=True)  # (B * M, 1)
        rel /= torch.where(scale > 0, scale, torch.ones_like(scale))[..., None]
    return flat, rel


def _relu_grad(grad: torch.Tensor, out: torch.Tensor) -> None:
    """grad *= (out > 0) in place, out = relu(z): autograd's own ReLU backward kernel (with an output
    argument, several times faster than multiplying by a boolean mask, which converts it first)."""
    torch.ops.aten.threshold_backward.grad_input(grad, out, 0.0, grad_input=grad)


def _mlp(
    r: torch.Tensor, params: tuple[torch.Tensor, ...], out: tuple[torch.Tensor, torch.Tensor, torch.Tensor]
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The three ReLU layers on rows r (R, 3) into the buffers `out`: (h1 (R, 32), h2, h3 (R, 16));
    params (A (32, 3), a, W2, b2, W3, b3)."""
    a, a_bias, w2, b2, w3, b3 = params
    h1, h2, h3 = (buf[: len(r)] for buf in out)
    torch.mm(r, a.t(), out=h1)
    h1.add_(a_bias).relu_()
    torch.mm(h1, w2.t(), out=h2)
    h2.add_(b2).relu_()
    torch.mm(h2, w3.t(), out=h3)
    h3.add_(b3).relu_()
    return h1, h2, h3


def _buffers(k: int, cin: int, params: tuple[torch.Tensor, ...], ref: torch.Tensor) -> dict[str, torch.Tensor]:
    """One chunk's work buffers: the three activations (widths from the MLP's weights), the gathered
    features and the kernel sums."""
    c = max(1, CHUNK_ROWS // k)
    new = ref.new_empty
    rows, (w1, w2, w3) = c * k, (params[0].shape[0], params[2].shape[0], params[4].shape[0])
    return {"h1": new(rows, w1), "h2": new(rows, w2), "h3": new(rows, w3), "f": new(rows, cin), "g": new(c, cin, w3)}


def _kernel_sum(h3: torch.Tensor, f: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """g^T = sum_k f_k h_k^T per output point: h3 (c, K, 16), f (c, K, Cin) -> out (c, Cin, 16)."""
    if f.shape[2] == 1:  # one input channel (cv0): a weighted sum, which a batched product does slowly
        return torch.sum(h3 * f, dim=1, keepdim=True, out=out)
    return torch.bmm(f.transpose(1, 2), h3, out=out)


def chunked_forward(
    x: torch.Tensor, flat: torch.Tensor, rel: torch.Tensor, params: tuple[torch.Tensor, ...], wf: torch.Tensor
) -> torch.Tensor:
    """out (B * M, Cout) of features x (B * N, Cin) at the offsets (module docstring), chunk by chunk;
    `wf` (Cin * 16, Cout) the layer's weight flattened as it is stored, divided by K."""
    rows, k = flat.shape
    cin = x.shape[1]
    buf = _buffers(k, cin, params, x)
    acts = (buf["h1"], buf["h2"], buf["h3"])
    out = x.new_empty(rows, wf.shape[1])
    step = max(1, CHUNK_ROWS // k)
    for s in range(0, rows, step):
        e = min(s + step, rows)
        c = e - s
        _, _, h3 = _mlp(rel[s:e].reshape(-1, rel.shape[-1]), params, acts)
        f = buf["f"][: c * k]
        torch.index_select(x, 0, flat[s:e].reshape(-1), out=f)
        g = _kernel_sum(h3.view(c, k, -1), f.view(c, k, cin), buf["g"][:c])
        torch.mm(g.view(c, -1), wf, out=out[s:e])
    return out


class PtConvFunction(torch.autograd.Function):
    """Autograd for `chunked_forward` (module docstring): inputs (x (B * N, Cin), flat indices, offsets,
    A, a, W2, b2, W3, b3, Wf), output (B * M, Cout); gradients for x and the seven parameters."""

    @staticmethod
    def forward(
        ctx: Any, x: torch.Tensor, flat: torch.Tensor, rel: torch.Tensor, *params: torch.Tensor
    ) -> torch.Tensor:
        mlp, wf = params[:6], params[6]
        ctx.save_for_backward(x, flat, rel, *params)
        return chunked_forward(x, flat, rel, mlp, wf)

    @staticmethod
    def backward(ctx: Any, *grads: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        (grad_out,) = grads
        x, flat, rel, a, a_bias, w2, b2, w3, b3, wf = ctx.saved_tensors
        rows, k = flat.shape
        cin, cout = x.shape[1], wf.shape[1]
        grad_out = grad_out.contiguous()
        buf = _buffers(k, cin, (a, a_bias, w2, b2, w3, b3), x)
        acts = (buf["h1"], buf["h2"], buf["h3"])
        d_acts = (torch.empty_like(buf["h3"]), torch.empty_like(buf["h2"]), torch.empty_like(buf["h1"]))
        df_buf = torch.empty_like(buf["f"])
        # the weight's transpose in both flatten orders: (Cout, Cin * 16) and (Cout, 16 * Cin)
        wf_t = wf.t().contiguous()
        wf_jt = wf.view(cin, -1, cout).transpose(0, 1).reshape(-1, cout).t().contiguous()
        dx = torch.zeros_like(x)
        da, da_bias = torch.zeros_like(a), torch.zeros_like(a_bias)
        dw2, db2, dw3, db3 = torch.zeros_like(w2), torch.zeros_like(b2), torch.zeros_like(w3), torch.zeros_like(b3)
        dwf = torch.zeros_like(wf)
        step = max(1, CHUNK_ROWS // k)
        for s in range(0, rows, step):
            e = min(s + step, rows)
            c = e - s
            r = rel[s:e].reshape(-1, rel.shape[-1])
            h1, h2, h3 = _mlp(r, (a, a_bias, w2, b2, w3, b3), acts)  # recomputed, not stored
            idx = flat[s:e].reshape(-1)
            f = buf["f"][: c * k]
            torch.index_select(x, 0, idx, out=f)
            h3k, fk = h3.view(c, k, -1), f.view(c, k, cin)
            g = _kernel_sum(h3k, fk, buf["g"][:c])
            go = grad_out[s:e]
            dwf.addmm_(g.view(c, -1).t(), go)
            dg_t = torch.mm(go, wf_t).view(c, cin, -1)  # d g^T (c, Cin, 16)
            dz3, dz2, dz1 = (d[: c * k] for d in d_acts)
            df = df_buf[: c * k]
            if cin == 1:
                torch.mul(fk, dg_t, out=dz3.view(c, k, -1))  # dh_k = f_k dg
                torch.sum(h3k * dg_t, dim=2, keepdim=True, out=df.view(c, k, 1))  # df_k = h_k . dg
            else:
                torch.bmm(fk, dg_t, out=dz3.view(c, k, -1))  # dh_k = dg f_k
                torch.bmm(h3k, torch.mm(go, wf_jt).view(c, -1, cin), out=df.view(c, k, cin))  # df_k = h_k^T dg
            dx.index_add_(0, idx, df)  # summed into each neighbour's row
            # back through the three ReLU layers
            _relu_grad(dz3, h3)
            dw3.addmm_(dz3.t(), h2)
            db3 += dz3.sum(0)
            torch.mm(dz3, w3, out=dz2)
            _relu_grad(dz2, h2)
            dw2.addmm_(dz2.t(), h1)
            db2 += dz2.sum(0)
            torch.mm(dz2, w2, out=dz1)
            _relu_grad(dz1, h1)
            da.addmm_(dz1.t(), r)
            da_bias += dz1.sum(0)
        return dx, None, None, da, da_bias, dw2, db2, dw3, db3, dwf
