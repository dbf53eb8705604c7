#!/usr/bin/env python3
"""Writes two fixtures for the parity tests of scc_loc::gpu::resample and scc_loc::imaging:

- tests/fixtures/bicubic_torch.safetensors: PyTorch F.interpolate (bicubic with and without
  scale_factor, bilinear) and PIL's antialiased BICUBIC resize (mode "F", float arithmetic) on
  small random inputs (seed 1234);
- tests/fixtures/prepare_query_pil.safetensors: the authors' query preprocessing on a real
  8-bit RGB image (PIL Image.resize(BICUBIC) in 8 bits, then ToTensor + ImageNet Normalize),
  from the MMIM pair VIS_IR_1 (--mmim, default data/mmim, the repository's copy).

Usage: python3 weights-tools/make_resample_fixture.py [--out-dir tests/fixtures] [--mmim DIR]
Needs torch, numpy, safetensors and Pillow.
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
    ap.add_argument("--out-dir", default="tests/fixtures")
    ap.add_argument("--mmim", default="data/mmim")
    args = ap.parse_args()
    out_path = f"{args.out_dir}/bicubic_torch.safetensors"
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
    save_file({k: v.float().contiguous() for k, v in t.items()}, out_path, metadata=meta)
    print("wrote", out_path, {k: tuple(v.shape) for k, v in t.items()}, meta)

    # The authors' query path on a real image: 8-bit PIL resize, ToTensor, Normalize.
    src = f"{args.mmim}/VIS_IR/VIS_IR_1/fixed.png"
    im = Image.open(src).convert("RGB")
    out_h, out_w = 70, 98
    small = np.asarray(im.resize((out_w, out_h), Image.BICUBIC), dtype=np.float32) / 255.0
    mean = np.array([0.485, 0.456, 0.406], dtype=np.float32)
    std = np.array([0.229, 0.224, 0.225], dtype=np.float32)
    q = ((small - mean) / std).transpose(2, 0, 1)[None]
    q_path = f"{args.out_dir}/prepare_query_pil.safetensors"
    save_file({"query": torch.from_numpy(np.ascontiguousarray(q))}, q_path,
              metadata={"source": "VIS_IR/VIS_IR_1/fixed.png", "size_hw": f"{out_h}x{out_w}", "pillow": Image.__version__})
    print("wrote", q_path, q.shape)


if __name__ == "__main__":
    main()
