#!/usr/bin/env python3
"""Writes tests/fixtures/roma_coarse.safetensors: a parity fixture for scc-loc's coarse global
matcher of RoMa (src/matching/roma/coarse.rs: Gaussian process + transformer coordinate decoder +
cls_to_flow_refine).

Reference modules are romatch's own classes (pip romatch = Parskatt/RoMa; LSXI7/RoMa_minima, the
copy SCC-Loc runs, has the same `GP`, `CosKernel`, `TransformerDecoder`, `Block`,
`MemEffAttention`, `Mlp` and `cls_to_flow_refine` up to two equivalent formulations, handled so):

  GP                 romatch.models.matcher.GP(CosKernel, T=0.2, gp_dim=GP_DIM, basis="fourier",
                     sigma_noise=0.1 (default), no_cov=True), as roma_models.py builds it. Run in
                     *train* mode: the pip GP then takes `torch.linalg.inv(K_yy + sigma I)` as
                     RoMa_minima always does (in eval mode pip uses a Cholesky solve); the GP has
                     no dropout or BatchNorm, so train mode changes nothing else. The GP casts its
                     inputs to f32 (`x.float()`), so its output is the reference's f32 result.
  decoder            romatch.models.transformer.TransformerDecoder(nn.Sequential(*[Block(DIM,
                     HEADS, attn_class=MemEffAttention)] * BLOCKS), DIM, RES**2 + 1,
                     is_classifier=True, amp=False, pos_enc=False); DIM = GP_DIM + FEAT_DIM.
                     Without xformers MemEffAttention is the plain Attention (pip: SDPA with the
                     default Dh^-0.5 scale; RoMa_minima: explicit softmax(q*scale @ k^T) @ v, the
                     same function). Run in float64 on the f32 GP output so that the stored
                     logits carry no reference rounding.
  cls_to_flow        romatch.utils.utils.cls_to_flow_refine on the float64 class logits.

Reduced widths (full RoMa: gp_dim 512, feat_dim 512, 8 heads, 5 blocks, res 64): GP_DIM 16,
FEAT_DIM 16, HEADS 8 (Dh 4), BLOCKS 2, RES 8. Every weight is random, LayerNorm affine
parameters included (their defaults would be an identity); to_out is scaled up so that the class
distribution is peaked (argmax ties rare). Inputs: batch 2, a rectangular 5x7 grid; A is a
smooth random field (bilinearly upsampled noise) and B = A sampled through a smooth random warp
plus noise, so that the GP has real structure to find.

The file holds the weights under the reference state_dict names (`decoder.gps.16.*`,
`decoder.embedding_decoder.*`, as weights-tools/convert_roma.py copies them) and

  f_a, f_b      [2, FEAT_DIM, 5, 7]   projected stride-16 features of A and B (GP inputs; the
                                      GP's x and y; f_a also enters the decoder)
  gp            [2, GP_DIM, 5, 7]     GP posterior mean (reference f32)
  cls           [2, RES^2, 5, 7]      decoder class logits (float64 reference, stored f32)
  certainty     [2, 1, 5, 7]          decoder certainty logits
  flow          [2, 2, 5, 7]          cls_to_flow_refine(cls)

Needs torch, einops, safetensors and romatch (pip install romatch). Run:
  python3 weights-tools/make_roma_coarse_fixture.py [--out PATH] [--seed N]
"""

from __future__ import annotations

import argparse
import json
import os

import torch
import torch.nn as nn
import torch.nn.functional as F
from safetensors.torch import save_file

GP_DIM = 16
FEAT_DIM = 16
HEADS = 8
BLOCKS = 2
RES = 8
T = 0.2  # roma_models.py kernel_temperature
BATCH = 2
H, W = 5, 7
TO_OUT_GAIN = 4.0  # why: peaked class distributions, so argmax near-ties stay rare


def build(seed: int):
    from romatch.models.matcher import GP, CosKernel
    from romatch.models.transformer import Block, MemEffAttention, TransformerDecoder

    torch.manual_seed(seed)
    gp = GP(CosKernel, T=T, learn_temperature=False, only_attention=False, gp_dim=GP_DIM, basis="fourier", no_cov=True)
    dim = GP_DIM + FEAT_DIM
    dec = TransformerDecoder(
        nn.Sequential(*[Block(dim, HEADS, attn_class=MemEffAttention) for _ in range(BLOCKS)]),
        dim,
        RES**2 + 1,
        is_classifier=True,
        amp=False,
        pos_enc=False,
    )
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for m in dec.modules():
            if isinstance(m, nn.LayerNorm):
                m.weight.uniform_(0.5, 1.5, generator=g)
                m.bias.uniform_(-0.3, 0.3, generator=g)
            if isinstance(m, nn.Linear) and m.bias is not None:
                m.bias.uniform_(-0.2, 0.2, generator=g)
        dec.to_out.weight.mul_(TO_OUT_GAIN)
    gp.train()  # the inverse path of RoMa_minima (see the docstring)
    return gp, dec.eval()


def smooth_field(g: torch.Generator, c: int) -> torch.Tensor:
    coarse = torch.randn(BATCH, c, 3, 4, generator=g)
    return F.interpolate(coarse, size=(H, W), mode="bilinear", align_corners=False)


def inputs(seed: int):
    g = torch.Generator().manual_seed(seed + 2)
    f_a = smooth_field(g, FEAT_DIM) + 0.05 * torch.randn(BATCH, FEAT_DIM, H, W, generator=g)
    ys, xs = torch.meshgrid(torch.linspace(-1 + 1 / H, 1 - 1 / H, H), torch.linspace(-1 + 1 / W, 1 - 1 / W, W), indexing="ij")
    base = torch.stack((xs, ys), dim=-1)[None].expand(BATCH, H, W, 2)
    disp = F.interpolate(0.3 * torch.randn(BATCH, 2, 2, 2, generator=g), size=(H, W), mode="bilinear", align_corners=False)
    grid = base + disp.permute(0, 2, 3, 1)
    f_b = F.grid_sample(f_a, grid, mode="bilinear", padding_mode="border", align_corners=False)
    f_b = f_b + 0.1 * torch.randn(BATCH, FEAT_DIM, H, W, generator=g)
    return f_a.contiguous(), f_b.contiguous()


def main() -> int:
    from romatch.utils.utils import cls_to_flow_refine

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    here = os.path.dirname(os.path.abspath(__file__))
    ap.add_argument("--out", default=os.path.join(here, "..", "tests", "fixtures", "roma_coarse.safetensors"))
    ap.add_argument("--seed", type=int, default=18)
    a = ap.parse_args()
    gp, dec = build(a.seed)
    f_a, f_b = inputs(a.seed)
    with torch.no_grad():
        post = gp(f_a, f_b)
        dec64 = dec.double()
        cls, cert, _ = dec64(post.double(), f_a.double(), None, "16")
        flow = cls_to_flow_refine(cls).permute(0, 3, 1, 2)
    out = {f"decoder.gps.16.{k}": v.float().contiguous() for k, v in gp.state_dict().items()}
    out.update({f"decoder.embedding_decoder.{k}": v.float().contiguous() for k, v in dec64.state_dict().items()})
    out.update(
        f_a=f_a,
        f_b=f_b,
        gp=post.float().contiguous(),
        cls=cls.float().contiguous(),
        certainty=cert.float().contiguous(),
        flow=flow.float().contiguous(),
    )
    meta = {"config": json.dumps(dict(gp_dim=GP_DIM, feat_dim=FEAT_DIM, heads=HEADS, blocks=BLOCKS, res=RES, T=T, seed=a.seed))}
    save_file(out, a.out, metadata=meta)
    top2 = cls.float().flatten(2).topk(2, dim=1).values
    print(f"wrote {a.out}: {len(out)} tensors; smallest top-2 logit gap {(top2[:, 0] - top2[:, 1]).min():.4f}")
    for k in sorted(out):
        print(f"  {k} {list(out[k].shape)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
