#!/usr/bin/env python3
"""Writes tests/fixtures/bicubic_torch.safetensors: reference outputs of PyTorch's
F.interpolate (bicubic with and without scale_factor, bilinear) and PIL's antialiased
BICUBIC resize (mode "F", float arithmetic) on small random inputs, for the parity tests of
scc_loc::gpu::resample.

Usage: python3 weights-tools/make_resample_fixture.py [--out tests/fixtures/bicubic_torch.safetensors]
Needs torch, numpy, safetensors and Pillow. Deterministic (seed 1234).
"""
import argparse
import json

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from safetensors.torch import save_file


def pil_resize_f(planes, out_h, out_w):
    """PIL Image.resize(BICUBIC) of every [H, W] plane in mode "F" (float32)."""
    flat = planes.reshape(-1, *planes.shape[-2:])
    outs = []
    for p in flat:
        im = Image.fromarray(p.astype(np.float32), mode="F")
        outs.append(np.asarray(im.resize((out_w, out_h), Image.BICUBIC), dtype=np.float32))
    return np.stack(outs).reshape(*planes.shape[:-2], out_h, out_w)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="tests/fixtures/bicubic_torch.safetensors")
    args = ap.parse_args()
    g = torch.Generator().manual_seed(1234)
    t = {}
    meta = {}

    # DINOv2 positional-embedding path: an M x M grid interpolated with
    # scale_factor = ((h0 + 0.1) / M, (w0 + 0.1) / M), recompute_scale_factor=None.
    m, dim, h0, w0 = 16, 5, 9, 23
    pos = torch.randn(1, dim, m, m, generator=g)
    sf = ((h0 + 0.1) / m, (w0 + 0.1) / m)
    out = F.interpolate(pos, mode="bicubic", scale_factor=sf, align_corners=False, antialias=False)
    assert tuple(out.shape[-2:]) == (h0, w0), out.shape
    t["pos_in"], t["pos_out"] = pos, out.contiguous()
    meta["pos_scale"] = json.dumps(sf)

    # Size path (ratio in/out), up in one axis and down in the other.
    x = torch.randn(2, 3, 11, 17, generator=g)
    t["size_in"] = x
    t["size_out"] = F.interpolate(x, size=(7, 29), mode="bicubic", align_corners=False, antialias=False).contiguous()
    t["bilinear_out"] = F.interpolate(x, size=(5, 40), mode="bilinear", align_corners=False, antialias=False).contiguous()

    # PIL antialiased bicubic, down by ~2.5 and up.
    img = torch.rand(3, 61, 83, generator=g)
    t["pil_in"] = img
    t["pil_down"] = torch.from_numpy(pil_resize_f(img.numpy(), 24, 37))
    t["pil_up"] = torch.from_numpy(pil_resize_f(img[:, :13, :9].contiguous().numpy(), 31, 20))

    meta["torch"] = torch.__version__
    meta["pillow"] = Image.__version__
    save_file({k: v.float().contiguous() for k, v in t.items()}, args.out, metadata=meta)
    print("wrote", args.out, {k: tuple(v.shape) for k, v in t.items()}, meta)


if __name__ == "__main__":
    main()
