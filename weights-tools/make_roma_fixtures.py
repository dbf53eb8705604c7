#!/usr/bin/env python3
"""Writes tests/fixtures/roma_encoder.safetensors: a parity fixture for scc-loc's VGG19-BN
encoder of RoMa (src/matching/roma/encoder.rs).

The reference module is romatch's own `romatch.models.encoders.VGG19` (Parskatt/RoMa, the
encoder of `CNNandDinov2`; LSXI7/RoMa_minima has the same class) with its `layers` rebuilt by
torchvision's `vgg.make_layers(cfg, batch_norm=True)[:40]` at reduced widths, so the module
tree, the layer indices (convs at 0, 3, 7, ..., 36; BatchNorm at +1, ReLU at +2, max-pools at 6,
13, 26, 39) and RoMa's forward (feature map of each stride taken just before its max-pool) are
the reference's, with 1/16 of the channels. Weights and biases are random, and so are the
BatchNorm affine parameters and running statistics (eval mode), so no BatchNorm is an identity.
The BatchNorms are folded with weights-tools/convert_roma.py (`fold_pairs`, the converter's
formula), and the file holds:

  encoder.cnn.layers.{c}.weight / .bias   folded f32 convs, c in convert_roma.VGG_CONVS
  input                                   [2, 3, H, W] f32 random image (H, W odd sizes)
  feat.{1,2,4,8}                          the reference's feature maps at strides 1, 2, 4, 8

Needs torch, torchvision, einops, loguru and romatch (pip install romatch; only its encoder is
imported). Run:  python3 weights-tools/make_roma_fixtures.py [--out PATH] [--seed N]
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import torch
import torch.nn as nn
import torchvision.models as tvm
from safetensors.torch import save_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import convert_roma  # noqa: E402
import roma_fixture_common  # noqa: E402

# torchvision vgg19_bn configuration "E" at 1/16 width, cut to features[:40] as RoMa does.
SMALL_CFG = [4, 4, "M", 8, 8, "M", 16, 16, 16, 16, "M", 32, 32, 32, 32, "M", 32, 32, 32, 32, "M"]
# Odd sizes: the floor of the max-pools is exercised (23 -> 11 -> 5 -> 2, 30 -> 15 -> 7 -> 3).
SIZE = (23, 30)
BATCH = 2


def build(seed: int) -> nn.Module:
    from romatch.models.encoders import VGG19

    torch.manual_seed(seed)
    enc = VGG19(pretrained=False)
    enc.layers = nn.ModuleList(tvm.vgg.make_layers(SMALL_CFG, batch_norm=True)[:40])
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for m in enc.layers:
            if isinstance(m, nn.Conv2d):
                m.bias.uniform_(-0.2, 0.2, generator=g)
            if isinstance(m, nn.BatchNorm2d):
                roma_fixture_common.randomize_batchnorm_(m, g)
    return enc.eval()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    here = os.path.dirname(os.path.abspath(__file__))
    ap.add_argument("--out", default=os.path.join(here, "..", "tests", "fixtures", "roma_encoder.safetensors"))
    ap.add_argument("--seed", type=int, default=8)
    a = ap.parse_args()
    enc = build(a.seed)
    x = torch.randn(BATCH, 3, *SIZE, generator=torch.Generator().manual_seed(a.seed + 2))
    with torch.no_grad():
        feats = enc(x)
    sd = {f"encoder.cnn.layers.{k}": v for k, v in enc.layers.state_dict().items()}
    pairs = [(f"encoder.cnn.layers.{c}", f"encoder.cnn.layers.{c + 1}") for c in convert_roma.VGG_CONVS]
    folded, _ = convert_roma.fold_pairs(sd, pairs)
    out = {f"{c}.{t}": folded[f"{c}.{t}"].float().contiguous() for c, _ in pairs for t in ("weight", "bias")}
    out["input"] = x.contiguous()
    for s in (1, 2, 4, 8):
        out[f"feat.{s}"] = feats[s].float().contiguous()
    meta = {"cfg": SMALL_CFG, "size": SIZE, "batch": BATCH, "seed": a.seed, "torch": torch.__version__,
            "reference": "romatch.models.encoders.VGG19 with make_layers(cfg, batch_norm=True)[:40]"}
    save_file(out, a.out, metadata={"config": json.dumps(meta)})
    print(f"{a.out}: {os.path.getsize(a.out)} bytes; " + ", ".join(f"feat.{s} {list(feats[s].shape)}" for s in (1, 2, 4, 8)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
