#!/usr/bin/env python3
"""Writes tests/fixtures/roma_refine.safetensors: a parity fixture for scc-loc's RoMa decoder
apart from the global matcher (src/matching/roma/refiner.rs, decoder.rs): the per-scale 1x1
projections, the ConvRefiners and the loop over scales, coarse pass and fine (upsample) pass.

The reference module is romatch's own `Decoder` (LSXI7/RoMa_minima romatch/models/matcher.py,
the copy MINIMA and SCC-Loc run; the pip romatch differs in matcher.py and local_correlation.py,
so this script imports a RoMa_minima tree given by --roma-src), assembled as
romatch/models/model_zoo/roma_models.py `roma_model` does, with reduced widths:

  pyramid channels   stride 16: 12 (stands in for DINOv2's 1024), 8: 10, 4: 8, 2: 6, 1: 4
  decoder.proj.{s}   Conv2d 1x1 + BatchNorm2d: 16: 12->8, 8: 10->8, 4: 8->6, 2: 6->4, 1: 4->3
  conv_refiner.{s}   ConvRefiner(dw=True, kernel_size=5, hidden_blocks=2, displacement_emb
                     "linear", corr_in_other=True, amp=False so the reference runs in f32),
                     hidden_dim = in_dim as in roma_models; local correlation radius 16: 2,
                     8: 3, 4: 2 (roma_models: 7, 3, 2), none at 2 and 1; disp_emb_dim 16: 8,
                     8: 6, 4: 4, 2: 4, 1: 3 (roma_models: 128, 64, 32, 16, 6)
  gps.16             GP(CosKernel, T=0.2, gp_dim=8, basis "fourier", no_cov=True)
  embedding_decoder  TransformerDecoder(1 Block(16, 2 heads, MemEffAttention), 16,
                     8**2 + 1 outputs, is_classifier=True, amp=False, pos_enc=False)
  Decoder            scales ["16", "8", "4", "2", "1"], detach=True

Weights are random (torch defaults, biases re-drawn, out_conv scaled by OUT_GAIN), and so are
the BatchNorm affine parameters and running statistics (eval mode). The BatchNorms of proj and of the refiner blocks
are folded with weights-tools/convert_roma.py (`fold_pairs`, the converter's formula). Two cases,
batch 2 each:

  coarse  input pyramid of a 48x64 image as the reference encoder sizes it (stride 16: the
          DINOv2 patch-14 grid 3x4; strides 8..1: 6x8, 12x16, 24x32, 48x64); upsample=False,
          scale_factor 1.
  fine    pyramid of a 32x40 image without stride 16 (4x5, 8x10, 16x20, 32x40); upsample=True
          with the coarse case's stride-1 flow and certainty (coarse.flow.1, coarse.certainty.1,
          not stored twice) as the initial ones, scale_factor sqrt(32*40 / (48*64)) as
          RegressionMatcher computes it for its upsample pass.

Tensors:
  decoder.proj.{s}.0.weight/.bias, decoder.conv_refiner.{s}.*   folded weights (f32)
  {case}.a.{s}, {case}.b.{s}             input pyramids of images A and B, [2, C, h, w]
  coarse.proj16.a / .b                   projected stride-16 features (the global matcher's input)
  coarse.gm.flow / coarse.gm.certainty   what the GP + decoder + cls_to_flow_refine give at 16
  {case}.flow.{s} / {case}.certainty.{s} the decoder's flow and certainty at every scale
  {case}.delta.{s}                       the refiner's output at every scale, [2, 3, h, w]
                                         (delta flow x, y, delta certainty)
Metadata: scale_factor per case.

Needs torch, einops, safetensors and a RoMa_minima checkout (kornia is only imported by romatch's
geometry utilities, none of which the decoder uses; a stand-in module is installed when it is
absent). Run:
  git -C RoMa_minima archive HEAD romatch | tar x -C /tmp/roma_minima_src
  python3 weights-tools/make_roma_refine_fixture.py --roma-src /tmp/roma_minima_src
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import types

import torch
import torch.nn as nn
from safetensors.torch import save_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import convert_roma  # noqa: E402
import roma_fixture_common  # noqa: E402

BATCH = 2
SCALES = ("16", "8", "4", "2", "1")
FEAT = {"16": 12, "8": 10, "4": 8, "2": 6, "1": 4}
PROJ = {"16": 8, "8": 8, "4": 6, "2": 4, "1": 3}
RADIUS = {"16": 2, "8": 3, "4": 2, "2": None, "1": None}
EMB = {"16": 8, "8": 6, "4": 4, "2": 4, "1": 3}
HIDDEN_BLOCKS = 2
GP_DIM = 8
HEADS = 2
CLS_RES = 8
COARSE_IMAGE = (48, 64)
FINE_IMAGE = (32, 40)
DINO_PATCH = 14
# out_conv weights and bias are multiplied by this, so the random refiners' corrections are a
# few units (|delta| ~ 0.1-0.3 with torch's default init) and move the flow by cells, as
# trained ones do; otherwise the flow parity would hardly see the refiners.
OUT_GAIN = 20.0


def sizes(image, with16):
    h, w = image
    out = {}
    if with16:
        out["16"] = (h // DINO_PATCH, w // DINO_PATCH)
    for s in (1, 2, 4, 8):
        out[str(s)] = (h // s, w // s)
    return out


def build(seed):
    from romatch.models.matcher import ConvRefiner, CosKernel, Decoder, GP
    from romatch.models.transformer import Block, MemEffAttention, TransformerDecoder

    torch.manual_seed(seed)
    dec_dim = GP_DIM + PROJ["16"]
    coord = TransformerDecoder(nn.Sequential(Block(dec_dim, HEADS, attn_class=MemEffAttention)), dec_dim,
                               CLS_RES ** 2 + 1, is_classifier=True, amp=False, pos_enc=False)
    refiners = {}
    for s in SCALES:
        r = RADIUS[s]
        c = 2 * PROJ[s] + EMB[s] + ((2 * r + 1) ** 2 if r else 0)
        refiners[s] = ConvRefiner(c, c, 3, kernel_size=5, dw=True, hidden_blocks=HIDDEN_BLOCKS,
                                  displacement_emb="linear", displacement_emb_dim=EMB[s],
                                  local_corr_radius=r, corr_in_other=True if r else None, amp=False,
                                  disable_local_corr_grad=True, bn_momentum=0.01)
    gp = GP(CosKernel, T=0.2, learn_temperature=False, only_attention=False, gp_dim=GP_DIM,
            basis="fourier", no_cov=True)
    proj = nn.ModuleDict({s: nn.Sequential(nn.Conv2d(FEAT[s], PROJ[s], 1, 1), nn.BatchNorm2d(PROJ[s])) for s in SCALES})
    dec = Decoder(coord, nn.ModuleDict({"16": gp}), proj, nn.ModuleDict(refiners), detach=True,
                  scales=list(SCALES))
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for m in dec.modules():
            if isinstance(m, nn.Conv2d) and m.bias is not None:
                m.bias.uniform_(-0.2, 0.2, generator=g)
            if isinstance(m, nn.BatchNorm2d):
                roma_fixture_common.randomize_batchnorm_(m, g)
        for r in dec.conv_refiner.values():
            r.out_conv.weight.mul_(OUT_GAIN)
            r.out_conv.bias.mul_(OUT_GAIN)
    return dec.eval()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    here = os.path.dirname(os.path.abspath(__file__))
    ap.add_argument("--out", default=os.path.join(here, "..", "tests", "fixtures", "roma_refine.safetensors"))
    ap.add_argument("--roma-src", required=True, help="directory holding RoMa_minima's romatch package")
    ap.add_argument("--seed", type=int, default=16)
    a = ap.parse_args()
    sys.path.insert(0, a.roma_src)
    try:
        import kornia  # noqa: F401
    except ImportError:
        sys.modules["kornia"] = types.ModuleType("kornia")
    import romatch.models.matcher as matcher
    if not os.path.abspath(matcher.__file__).startswith(os.path.abspath(a.roma_src)):
        raise SystemExit(f"romatch imported from {matcher.__file__}, not from --roma-src")

    dec = build(a.seed)
    g = torch.Generator().manual_seed(a.seed + 2)

    def pyramid(image, with16):
        return {int(s): torch.randn(BATCH, FEAT[s], *hw, generator=g) for s, hw in sizes(image, with16).items()}

    out = {}
    captured = {}

    def pre_hook(_mod, args, kwargs):
        captured["x"], captured["y"], captured["flow"] = args[0], args[1], args[2]
        captured["certainty"] = kwargs["logits"]

    deltas = {}

    def post_hook(stride):
        def hook(_mod, _args, output):
            deltas[stride] = torch.cat(output, dim=1)
        return hook

    for s in SCALES:
        dec.conv_refiner[s].register_forward_hook(post_hook(int(s)))

    meta = {}
    with torch.no_grad():
        fa, fb = pyramid(COARSE_IMAGE, True), pyramid(COARSE_IMAGE, True)
        h = dec.conv_refiner["16"].register_forward_pre_hook(pre_hook, with_kwargs=True)
        coarse = dec(fa, fb, upsample=False, scale_factor=1.0)
        h.remove()
        for name, p in (("a", fa), ("b", fb)):
            for s, t in p.items():
                out[f"coarse.{name}.{s}"] = t
        out["coarse.proj16.a"], out["coarse.proj16.b"] = captured["x"], captured["y"]
        out["coarse.gm.flow"], out["coarse.gm.certainty"] = captured["flow"], captured["certainty"]
        for s, c in coarse.items():
            out[f"coarse.flow.{s}"], out[f"coarse.certainty.{s}"] = c["flow"], c["certainty"]
            out[f"coarse.delta.{s}"] = deltas[s]
        print("coarse |delta| max per scale:", {s: round(float(d.abs().max()), 3) for s, d in deltas.items()})
        meta["coarse.scale_factor"] = "1.0"

        sf = math.sqrt(FINE_IMAGE[0] * FINE_IMAGE[1] / (COARSE_IMAGE[0] * COARSE_IMAGE[1]))
        ga, gb = pyramid(FINE_IMAGE, False), pyramid(FINE_IMAGE, False)
        init_flow, init_cert = coarse[1]["flow"], coarse[1]["certainty"]
        fine = dec(ga, gb, upsample=True, flow=init_flow, certainty=init_cert, scale_factor=sf)
        for name, p in (("a", ga), ("b", gb)):
            for s, t in p.items():
                out[f"fine.{name}.{s}"] = t
        for s, c in fine.items():
            out[f"fine.flow.{s}"], out[f"fine.certainty.{s}"] = c["flow"], c["certainty"]
            out[f"fine.delta.{s}"] = deltas[s]
        meta["fine.scale_factor"] = repr(sf)

    sd = {f"decoder.{k}": v for k, v in dec.state_dict().items()}
    pairs = [(f"decoder.proj.{s}.0", f"decoder.proj.{s}.1") for s in SCALES]
    for s in SCALES:
        pre = f"decoder.conv_refiner.{s}"
        pairs.append((f"{pre}.block1.0", f"{pre}.block1.1"))
        pairs += [(f"{pre}.hidden_blocks.{j}.0", f"{pre}.hidden_blocks.{j}.1") for j in range(HIDDEN_BLOCKS)]
    folded, _ = convert_roma.fold_pairs(sd, pairs)
    for k, v in folded.items():
        if k.startswith("decoder.proj.") or k.startswith("decoder.conv_refiner."):
            if not k.endswith("num_batches_tracked"):
                out[k] = v
    out = {k: v.float().contiguous() for k, v in out.items()}
    save_file(out, a.out, metadata=meta)
    n = sum(v.numel() for v in out.values())
    print(f"wrote {a.out}: {len(out)} tensors, {n} values, scale factors {meta}")
    for s in SCALES:
        if int(s) in coarse:
            c = coarse[int(s)]
            print(f"  coarse {s}: flow range [{c['flow'].min():.3f}, {c['flow'].max():.3f}], certainty "
                  f"[{c['certainty'].min():.3f}, {c['certainty'].max():.3f}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
