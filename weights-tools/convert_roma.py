#!/usr/bin/env python3
"""Converts a RoMa / MINIMA-RoMa matcher checkpoint (`roma_outdoor.pth`, `minima_roma.pth`) to
safetensors with every BatchNorm folded into the convolution that precedes it.

The checkpoint is the state_dict of romatch's RegressionMatcher (Parskatt/RoMa
romatch/models/model_zoo/roma_models.py `roma_model`, identical in LSXI7/RoMa_minima, the copy
MINIMA and SCC-Loc run), flat or wrapped under "model". It does not contain the DINOv2 ViT-L/14
(RoMa keeps it out of the module tree); that is the backbone's own official checkpoint, converted
by convert.py.

Which BatchNorm follows which convolution (all BatchNorm2d, eps 1e-5, eval mode):

  encoder.cnn.layers.*   torchvision vgg19_bn().features[:40]: each 3x3 conv (padding 1) at
                         index c is followed by its BatchNorm at c+1 and a ReLU at c+2; max-pools
                         at 6, 13, 26, 39 (feature maps for strides 1, 2, 4, 8 are taken just
                         before them; the pool at 39 is never used). Convs:
                         0 (3->64), 3 (64->64) | 7 (64->128), 10 (128->128) |
                         14 (128->256), 17, 20, 23 (256->256) | 27 (256->512), 30, 33, 36 (512)
  decoder.proj.{s}       Sequential(Conv2d 1x1 at .0, BatchNorm2d at .1), no activation;
                         s = 16 (1024->512, on the DINOv2 tokens), 8 (512->512), 4 (256->256),
                         2 (128->64), 1 (64->9)
  decoder.conv_refiner.{s}.block1 and .hidden_blocks.{j} (j = 0..7), for s in 16, 8, 4, 2, 1:
                         Sequential(depthwise Conv2d 5x5 padding 2, groups = channels, at .0;
                         BatchNorm2d at .1; ReLU at .2; Conv2d 1x1 at .3): the BatchNorm folds
                         into .0 (per output channel, so depthwise is no different)

So 12 + 5 + 5 * 9 = 62 BatchNorms are folded. For conv weight W, bias b (0 if absent) and
BatchNorm (gamma, beta, mean, var, eps): s = gamma / sqrt(var + eps), W' = W * s (per output
channel), b' = (b - mean) * s + beta; computed in float64, then stored in the output dtype.
The BatchNorm tensors (weight, bias, running_mean, running_var, num_batches_tracked) are
dropped; every other tensor is copied unchanged (the coordinate decoder's 5 transformer blocks,
which have no qkv bias, its to_out, the GP's pos_conv, the refiners' .3 1x1 convs, out_conv,
disp_emb). The inferred widths are written as JSON in __metadata__["config"], and the file is
reloaded and checked.

Examples:
  python3 weights-tools/convert_roma.py minima_roma.pth minima_roma.safetensors
  python3 weights-tools/convert_roma.py roma_outdoor.pth roma_outdoor_f16.safetensors --f16
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys

import torch
from safetensors.torch import load_file, save_file

BN_EPS = 1e-5  # nn.BatchNorm2d default; RoMa and torchvision's vgg19_bn do not change it
# torchvision vgg19_bn features: indices of the 3x3 convs in features[:40] (each followed by
# BatchNorm at +1, ReLU at +2), and of the max-pools.
VGG_CONVS = (0, 3, 7, 10, 14, 17, 20, 23, 27, 30, 33, 36)
VGG_POOLS = (6, 13, 26, 39)
# The VGG conv whose output is the stride-s feature map (the last conv before the pool).
VGG_FEATURE_CONV = {1: 3, 2: 10, 4: 23, 8: 36}
SCALES = ("16", "8", "4", "2", "1")
REFINER_HIDDEN_BLOCKS = 8  # roma_models.py: hidden_blocks = 8
REFINER_KERNEL = 5  # roma_models.py: kernel_size = 5, dw = True
REFINER_CORR_SCALES = {"16", "8", "4"}  # scales with a local correlation (radius 7, 3, 2)
DECODER_HEADS = 8  # roma_models.py: Block(decoder_dim, 8, ...) (not recoverable from shapes)
BN_SUFFIXES = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")
WRAPPER_KEYS = ("model", "state_dict")


class ConvertError(Exception):
    pass


def bn_conv_pairs(sd: dict) -> list[tuple[str, str]]:
    """(conv prefix, BatchNorm prefix) for every BatchNorm of the RoMa matcher, in the order of
    the module docstring. Refiner block counts are taken from the checkpoint's keys."""
    pairs = [(f"encoder.cnn.layers.{c}", f"encoder.cnn.layers.{c + 1}") for c in VGG_CONVS]
    pairs += [(f"decoder.proj.{s}.0", f"decoder.proj.{s}.1") for s in SCALES]
    for s in SCALES:
        pre = f"decoder.conv_refiner.{s}"
        pairs.append((f"{pre}.block1.0", f"{pre}.block1.1"))
        for j in range(_count(sd, rf"{re.escape(pre)}\.hidden_blocks\.(\d+)\.0\.weight")):
            pairs.append((f"{pre}.hidden_blocks.{j}.0", f"{pre}.hidden_blocks.{j}.1"))
    return pairs


def _count(sd: dict, pattern: str) -> int:
    idx = {int(m.group(1)) for k in sd for m in [re.fullmatch(pattern, k)] if m}
    n = len(idx)
    if idx != set(range(n)):
        raise ConvertError(f"non-contiguous indices for {pattern}: {sorted(idx)}")
    return n


def _shape(sd, k):
    if k not in sd:
        raise ConvertError(f"missing tensor '{k}'")
    return list(sd[k].shape)


def infer_config(sd: dict) -> dict:
    """Widths of the matcher from the tensor shapes, with the structural checks that tie them
    together (refiner input = 2 x projected features + displacement embedding + correlation
    window), so a wrong or truncated checkpoint fails with the tensor's name."""
    vgg = []
    for c in VGG_CONVS:
        o, i, kh, kw = _shape(sd, f"encoder.cnn.layers.{c}.weight")
        if (kh, kw) != (3, 3):
            raise ConvertError(f"tensor 'encoder.cnn.layers.{c}.weight': expected a 3x3 kernel, found {kh}x{kw}")
        if vgg and i != vgg[-1]:
            raise ConvertError(f"tensor 'encoder.cnn.layers.{c}.weight': {i} input channels, "
                               f"the previous conv gives {vgg[-1]}")
        if not vgg and i != 3:
            raise ConvertError(f"tensor 'encoder.cnn.layers.0.weight': expected 3 input channels, found {i}")
        vgg.append(o)
    feat = {int(s): vgg[VGG_CONVS.index(c)] for s, c in VGG_FEATURE_CONV.items()}
    proj = {}
    for s in SCALES:
        o, i, kh, kw = _shape(sd, f"decoder.proj.{s}.0.weight")
        if (kh, kw) != (1, 1):
            raise ConvertError(f"tensor 'decoder.proj.{s}.0.weight': expected 1x1, found {kh}x{kw}")
        if s != "16" and i != feat[int(s)]:
            raise ConvertError(f"tensor 'decoder.proj.{s}.0.weight': {i} input channels, but the VGG "
                               f"stride-{s} features have {feat[int(s)]}")
        proj[s] = {"in": i, "out": o}
    gp_dim = _shape(sd, "decoder.gps.16.pos_conv.weight")[0]
    dec_dim = gp_dim + proj["16"]["out"]
    n_dec = _count(sd, r"decoder\.embedding_decoder\.blocks\.(\d+)\.norm1\.weight")
    to_out = _shape(sd, "decoder.embedding_decoder.to_out.weight")
    if to_out[1] != dec_dim:
        raise ConvertError(f"tensor 'decoder.embedding_decoder.to_out.weight': input {to_out[1]}, "
                           f"expected gp_dim + proj16 = {dec_dim}")
    cls_res = int(round(math.sqrt(to_out[0] - 1)))
    if cls_res * cls_res + 1 != to_out[0]:
        raise ConvertError(f"tensor 'decoder.embedding_decoder.to_out.weight': {to_out[0]} outputs "
                           "is not res^2 + 1 (anchor logits + certainty)")
    refiners = {}
    for s in SCALES:
        pre = f"decoder.conv_refiner.{s}"
        c, g, kh, kw = _shape(sd, f"{pre}.block1.0.weight")
        if g != 1 or (kh, kw) != (REFINER_KERNEL, REFINER_KERNEL):
            raise ConvertError(f"tensor '{pre}.block1.0.weight': expected depthwise [{c}, 1, 5, 5], "
                               f"found {_shape(sd, pre + '.block1.0.weight')}")
        emb = _shape(sd, f"{pre}.disp_emb.weight")[0]
        corr = c - 2 * proj[s]["out"] - emb
        radius = None
        if s in REFINER_CORR_SCALES:
            radius = (int(round(math.sqrt(max(corr, 0)))) - 1) // 2
            if (2 * radius + 1) ** 2 != corr or radius < 1:
                raise ConvertError(f"tensor '{pre}.block1.0.weight': {c} channels = 2*{proj[s]['out']} "
                                   f"+ {emb} + {corr}, and {corr} is not a (2r+1)^2 correlation window")
        elif corr != 0:
            raise ConvertError(f"tensor '{pre}.block1.0.weight': {c} channels, expected 2*{proj[s]['out']} + {emb}")
        out = _shape(sd, f"{pre}.out_conv.weight")
        refiners[s] = {"channels": c, "disp_emb_dim": emb, "local_corr_radius": radius,
                       "hidden_blocks": _count(sd, rf"{re.escape(pre)}\.hidden_blocks\.(\d+)\.0\.weight"),
                       "out": out[0]}
    return {
        "vgg_channels": vgg,
        "proj": proj,
        "gp_dim": gp_dim,
        "decoder_dim": dec_dim,
        "decoder_blocks": n_dec,
        "decoder_heads": DECODER_HEADS,
        "decoder_mlp_hidden": _shape(sd, "decoder.embedding_decoder.blocks.0.mlp.fc1.weight")[0],
        "cls_to_coord_res": cls_res,
        "refiners": refiners,
    }


def expected_shapes(cfg: dict) -> dict:
    """Every tensor of the RegressionMatcher state_dict for these widths (BatchNorms included)."""
    e = {}

    def conv(name, o, i, k, bias=True):
        e[name + ".weight"] = [o, i, k, k]
        if bias:
            e[name + ".bias"] = [o]

    def bn(name, c):
        for suf in BN_SUFFIXES[:4]:
            e[f"{name}.{suf}"] = [c]
        e[f"{name}.num_batches_tracked"] = []

    cin = 3
    for c, o in zip(VGG_CONVS, cfg["vgg_channels"]):
        conv(f"encoder.cnn.layers.{c}", o, cin, 3)
        bn(f"encoder.cnn.layers.{c + 1}", o)
        cin = o
    for s, p in cfg["proj"].items():
        conv(f"decoder.proj.{s}.0", p["out"], p["in"], 1)
        bn(f"decoder.proj.{s}.1", p["out"])
    conv("decoder.gps.16.pos_conv", cfg["gp_dim"], 2, 1)
    d, hid = cfg["decoder_dim"], cfg["decoder_mlp_hidden"]
    for b in range(cfg["decoder_blocks"]):
        pre = f"decoder.embedding_decoder.blocks.{b}"
        e.update({f"{pre}.norm1.weight": [d], f"{pre}.norm1.bias": [d],
                  f"{pre}.attn.qkv.weight": [3 * d, d],  # Block(..., qkv_bias=False default)
                  f"{pre}.attn.proj.weight": [d, d], f"{pre}.attn.proj.bias": [d],
                  f"{pre}.norm2.weight": [d], f"{pre}.norm2.bias": [d],
                  f"{pre}.mlp.fc1.weight": [hid, d], f"{pre}.mlp.fc1.bias": [hid],
                  f"{pre}.mlp.fc2.weight": [d, hid], f"{pre}.mlp.fc2.bias": [d]})
    r = cfg["cls_to_coord_res"]
    e["decoder.embedding_decoder.to_out.weight"] = [r * r + 1, d]
    e["decoder.embedding_decoder.to_out.bias"] = [r * r + 1]
    for s, rf in cfg["refiners"].items():
        pre = f"decoder.conv_refiner.{s}"
        c = rf["channels"]
        for blk in ["block1"] + [f"hidden_blocks.{j}" for j in range(rf["hidden_blocks"])]:
            conv(f"{pre}.{blk}.0", c, 1, REFINER_KERNEL)
            bn(f"{pre}.{blk}.1", c)
            conv(f"{pre}.{blk}.3", c, c, 1)
        conv(f"{pre}.out_conv", rf["out"], c, 1)
        conv(f"{pre}.disp_emb", rf["disp_emb_dim"], 2, 1)
    return e


def validate(sd: dict, cfg: dict) -> None:
    want = expected_shapes(cfg)
    problems = []
    for k, shape in want.items():
        if k not in sd:
            if not k.endswith(".num_batches_tracked"):  # absent from pre-1.0 checkpoints; unused
                problems.append(f"missing tensor '{k}' (expected shape {shape})")
        elif list(sd[k].shape) != shape:
            problems.append(f"tensor '{k}': expected shape {shape}, found {list(sd[k].shape)}")
    for k in sd:
        if k not in want:
            problems.append(f"unexpected tensor '{k}' (shape {list(sd[k].shape)})")
    if problems:
        raise ConvertError("checkpoint does not match the RoMa matcher layout:\n  " + "\n  ".join(problems))


def fold(sd: dict, eps: float = BN_EPS) -> tuple[dict, list[tuple[str, str]]]:
    """Returns (new state_dict in float64 for the folded convs, original tensors otherwise;
    the (conv, bn) pairs folded)."""
    return fold_pairs(sd, bn_conv_pairs(sd), eps)


def fold_pairs(sd: dict, pairs: list[tuple[str, str]], eps: float = BN_EPS) -> tuple[dict, list[tuple[str, str]]]:
    """fold() over the given (conv, bn) prefixes only (e.g. the VGG encoder of a parity
    fixture, weights-tools/make_roma_fixtures.py)."""
    out = {}
    bn_prefixes = {bn for _, bn in pairs}
    for k, v in sd.items():
        if k.rsplit(".", 1)[0] not in bn_prefixes:
            out[k] = v
    for conv, bn in pairs:
        w = sd[f"{conv}.weight"].double()
        b = sd[f"{conv}.bias"].double() if f"{conv}.bias" in sd else torch.zeros(w.shape[0], dtype=torch.float64)
        gamma, beta = sd[f"{bn}.weight"].double(), sd[f"{bn}.bias"].double()
        mean, var = sd[f"{bn}.running_mean"].double(), sd[f"{bn}.running_var"].double()
        if (var < 0).any():
            raise ConvertError(f"tensor '{bn}.running_var' has negative entries")
        s = gamma / torch.sqrt(var + eps)
        out[f"{conv}.weight"] = w * s.reshape(-1, *([1] * (w.dim() - 1)))
        out[f"{conv}.bias"] = (b - mean) * s + beta
    return out, pairs


def load_checkpoint(path: str, trust_pickle: bool = False) -> dict:
    if path.endswith(".safetensors"):
        return load_file(path)
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001
        if not trust_pickle:
            raise ConvertError(f"{path}: torch.load(weights_only=True) refused it ({type(e).__name__}: {e}); "
                               "if you trust the file, rerun with --trust-pickle") from e
        obj = torch.load(path, map_location="cpu", weights_only=False)
    if isinstance(obj, dict) and obj and all(isinstance(v, torch.Tensor) for v in obj.values()):
        sd = obj
    elif isinstance(obj, dict) and any(isinstance(obj.get(k), dict) for k in WRAPPER_KEYS):
        inner = next(obj[k] for k in WRAPPER_KEYS if isinstance(obj.get(k), dict))
        sd = {k: v for k, v in inner.items() if isinstance(v, torch.Tensor)}
    else:
        top = list(obj.keys())[:10] if isinstance(obj, dict) else type(obj).__name__
        raise ConvertError(f"{path}: not a state_dict, nor one under {WRAPPER_KEYS} (top level: {top})")
    # DataParallel / compiled-model prefixes
    for p in ("module.", "_orig_mod."):
        if sd and all(k.startswith(p) for k in sd):
            sd = {k[len(p):]: v for k, v in sd.items()}
    return sd


def convert(src: str, dst: str, f16: bool = False, trust_pickle: bool = False, quiet: bool = False) -> dict:
    sd = load_checkpoint(src, trust_pickle)
    cfg = infer_config(sd)
    validate(sd, cfg)
    folded, pairs = fold(sd)
    dtype = torch.float16 if f16 else torch.float32
    out = {k: v.to(dtype).contiguous() for k, v in sorted(folded.items())}
    meta = dict(cfg, dtype="f16" if f16 else "f32", bn_eps=BN_EPS, bn_folded=len(pairs),
                folded_into=[c for c, _ in pairs], source=os.path.basename(src))
    save_file(out, dst, metadata={"config": json.dumps(meta), "format": "pt"})
    back = load_file(dst)
    if set(back) != set(out):
        raise ConvertError(f"{dst}: reloaded names differ: {sorted(set(back) ^ set(out))[:8]}")
    for k, v in out.items():
        if back[k].dtype != dtype or not torch.equal(back[k], v):
            raise ConvertError(f"{dst}: tensor '{k}' differs after reload")
    if not quiet:
        n = sum(v.numel() for v in out.values())
        print(f"{src} -> {dst}: {len(out)} tensors ({n} parameters), {len(pairs)} BatchNorms folded, "
              f"{meta['dtype']}, {os.path.getsize(dst)} bytes; reload check passed")
        print("config: " + json.dumps(cfg))
    return cfg


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("src", help="minima_roma.pth / roma_outdoor.pth (flat state_dict or under 'model')")
    ap.add_argument("dst", help="output .safetensors")
    ap.add_argument("--f16", action="store_true", help="store f16 (folding is done in float64 first)")
    ap.add_argument("--trust-pickle", action="store_true",
                    help="allow torch.load(weights_only=False) for checkpoints holding non-tensor objects")
    args = ap.parse_args()
    try:
        convert(args.src, args.dst, args.f16, args.trust_pickle)
    except ConvertError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
