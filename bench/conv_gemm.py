"""Would the compact network's circular convolutions train faster as im2col + one GEMM?

Each conv layer of ``CompactEncoder`` (9->32 k5 s2 over 128 sectors, 32->32 k5 s2 over 64,
32->64 k3 s2 over 32) is timed forward + backward at the update's minibatch (4,096) two ways,
interleaved, with the same weights, input and output gradient:

* ``conv``: the build's ``CircularConv1d`` path (one ``torch.cat`` for the wrap, ``F.conv1d``,
  oneDNN on CPU), channels first;
* ``gemm``: channels last, the wrapped input unfolded into ``(B * L_out, K * C)`` rows and
  multiplied by the ``(C_out, K * C)`` weight in one ``addmm``; a hand-written backward (two GEMMs
  and K strided adds for the input gradient).

The first layer needs no input gradient (its input is the observation), as in training. Before
timing, the GEMM path's output and gradients are checked against the conv path's.

    .venv/bin/python bench/conv_gemm.py --threads 2

docs/performance.md ("The update against this CPU's peak") has the result: -27% for the three layers
alone, no gain end to end when built into the network (commit 746d6c8, reverted).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import torch
import torch.nn.functional as F

LAYERS = ((9, 32, 5, 2, 128), (32, 32, 5, 2, 64), (32, 64, 3, 2, 32))
"""(C_in, C_out, kernel, stride, length) of CompactEncoder's default conv stack."""


def conv_path(x, w, b, stride):
    """``(B, C, L) -> (B, C_out, L_out)``, as ``escort_agent.model.CircularConv1d``."""
    p = w.shape[-1] // 2
    return F.conv1d(torch.cat([x[..., -p:], x, x[..., :p]], -1), w, b, stride)


class GemmConv(torch.autograd.Function):
    """Circular conv, channels last: ``(B, L, C) -> (B, L_out, C_out)``."""

    @staticmethod
    def forward(ctx, x, w, b, stride: int, need_dx: bool):
        n, length, c = x.shape
        c_out, _, k = w.shape
        p = k // 2
        xp = torch.cat([x[:, length - p:], x, x[:, :p]], 1)
        l_out = (length + 2 * p - k) // stride + 1
        cols = xp.unfold(1, k, stride).transpose(2, 3).reshape(n * l_out, k * c)  # rows ordered (k, c)
        wm = w.permute(0, 2, 1).reshape(c_out, k * c)
        ctx.save_for_backward(cols, wm)
        ctx.meta = (n, length, c, k, p, stride, l_out, c_out, need_dx)
        return torch.addmm(b, cols, wm.t()).view(n, l_out, c_out)

    @staticmethod
    def backward(ctx, g):
        cols, wm = ctx.saved_tensors
        n, length, c, k, p, stride, l_out, c_out, need_dx = ctx.meta
        g2 = g.reshape(n * l_out, c_out)
        dw = (g2.t() @ cols).view(c_out, k, c).permute(0, 2, 1)
        db = g2.sum(0)
        dx = None
        if need_dx:
            dcols = (g2 @ wm).view(n, l_out, k, c)
            dxp = torch.zeros(n, length + 2 * p, c)
            for j in range(k):
                dxp[:, j:j + stride * (l_out - 1) + 1:stride] += dcols[:, :, j]
            dx = dxp[:, p:p + length].clone()
            if p:
                dx[:, :p] += dxp[:, length + p:]
                dx[:, length - p:] += dxp[:, :p]
        return dx, dw, db, None, None


def check(layer, batch: int = 64) -> None:
    """The GEMM path's output and gradients equal the conv path's (float32 rounding)."""
    c_in, c_out, k, s, length = layer
    gen = torch.Generator().manual_seed(0)
    w = torch.randn(c_out, c_in, k, generator=gen, requires_grad=True)
    b = torch.randn(c_out, generator=gen, requires_grad=True)
    x = torch.rand(batch, c_in, length, generator=gen, requires_grad=True)
    y = conv_path(x, w, b, s)
    g = torch.randn(y.shape, generator=gen)
    y.backward(g)
    ref = (y.detach(), w.grad.clone(), b.grad.clone(), x.grad.clone())
    w.grad = b.grad = None
    xcl = x.detach().transpose(1, 2).contiguous().requires_grad_(True)
    y2 = GemmConv.apply(xcl, w, b, s, True)
    y2.backward(g.transpose(1, 2).contiguous())
    for name, a, r in (("output", y2.detach().transpose(1, 2), ref[0]), ("weight grad", w.grad, ref[1]),
                       ("bias grad", b.grad, ref[2]), ("input grad", xcl.grad.transpose(1, 2), ref[3])):
        if not torch.allclose(a, r, rtol=1e-4, atol=1e-4):
            sys.exit(f"conv_gemm: {name} of layer {layer} differs: max |diff| {(a - r).abs().max():.3g}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--rounds", type=int, default=8)
    args = ap.parse_args(argv)
    if args.threads < 1 or args.batch < 1 or args.rounds < 1:
        print("conv_gemm: error: --threads, --batch and --rounds must be >= 1", file=sys.stderr)
        return 2
    torch.set_num_threads(args.threads)
    totals = {"conv": 0.0, "gemm": 0.0}
    for i, layer in enumerate(LAYERS):
        check(layer)
        c_in, c_out, k, s, length = layer
        need_dx = i > 0
        w = torch.randn(c_out, c_in, k, requires_grad=True)
        b = torch.randn(c_out, requires_grad=True)
        x = torch.rand(args.batch, c_in, length, requires_grad=need_dx)
        xcl = x.detach().transpose(1, 2).contiguous().requires_grad_(need_dx)
        g = torch.randn(conv_path(x, w, b, s).shape)
        gcl = g.transpose(1, 2).contiguous()
        runs = {"conv": lambda: conv_path(x, w, b, s).backward(g),
                "gemm": lambda: GemmConv.apply(xcl, w, b, s, need_dx).backward(gcl)}
        times: dict[str, list[float]] = {key: [] for key in runs}
        for f in runs.values():
            f(), f()
        for _ in range(args.rounds):
            for key, f in runs.items():
                t0 = time.perf_counter()
                f()
                times[key].append(time.perf_counter() - t0)
        med = {key: 1e3 * statistics.median(v) for key, v in times.items()}
        for key in totals:
            totals[key] += med[key]
        print(f"layer {c_in:2d}->{c_out:2d} k{k} s{s} over {length:3d}: conv {med['conv']:6.1f} ms, "
              f"gemm {med['gemm']:6.1f} ms ({med['gemm'] / med['conv'] - 1:+.0%})", flush=True)
    print(f"all three, forward + backward at batch {args.batch}, {args.threads} threads: conv {totals['conv']:.1f} ms, "
          f"gemm {totals['gemm']:.1f} ms ({totals['gemm'] / totals['conv'] - 1:+.0%})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
