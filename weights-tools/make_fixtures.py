#!/usr/bin/env python3
"""Writes DINOv2 parity fixtures: the official architecture (facebookresearch/dinov2's
DinoVisionTransformer, built the way dinov2/hub/backbones.py builds the published models) at
tiny sizes with random weights, run on random inputs, with its reference outputs.

One safetensors file per case, tests/fixtures/dinov2_<case>.safetensors, holding
  <official weight names>     every tensor of the model's state_dict (mask_token included)
  input                       [B,3,H,W] f32 (already "normalised": random N(0,1))
  out.embed                   [B,1+R+N,D] tokens entering block 0 (cls, registers, patches)
  out.pos_embed               [1+N,D] positional embedding as added (interpolated or not)
  out.blocks.{i}              [B,1+R+N,D] tokens after block i, before the final norm
  out.x_norm_clstoken         [B,D]
  out.x_norm_regtokens        [B,R,D] (only when R > 0)
  out.x_norm_patchtokens      [B,N,D] patch tokens row-major over the (H/14, W/14) grid
  out.gem                     [B,D] L2-normalised GeM (p=4, clamp 1e-6) of x_norm_patchtokens
  out.cls_l2                  [B,D] L2-normalised x_norm_clstoken
and __metadata__["config"], a JSON object describing the case (see README.md).

Usage: python3 weights-tools/make_fixtures.py [--out tests/fixtures] [--seed 20261213]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import torch  # noqa: E402
from safetensors.torch import load_file, save_file  # noqa: E402

import dinov2_common as dc  # noqa: E402

DEFAULT_SEED = 20261213

# Cases. head_dim is 16 everywhere (embed_dim / num_heads). pos_grid is M, the side of the
# square grid the positional embedding was built for (img_size = 14*M); hw is the input size.
CASES = [
    # (a) grid matches pos_embed, square: the interpolation is skipped. Batch 2.
    dict(name="a_grid_match", embed_dim=32, depth=2, num_heads=2, regs=0, pos_grid=4,
         hw=(56, 56), batch=2, ffn_layer="mlp"),
    # (b) 4 registers, rectangular 42x70 (3x5 grid) from a 4x4 pos_embed: rows down, cols up.
    dict(name="b_reg4_rect", embed_dim=32, depth=2, num_heads=2, regs=4, pos_grid=4,
         hw=(42, 70), batch=1, ffn_layer="mlp"),
    # (c) registers, depth 3, 4 heads; 98x56 (7x4 grid) from a 5x5 pos_embed: rows up, cols
    # down (the opposite of b). Batch 2.
    dict(name="c_reg4_depth3_rect", embed_dim=64, depth=3, num_heads=4, regs=4, pos_grid=5,
         hw=(98, 56), batch=2, ffn_layer="mlp"),
    # (d) square input whose grid differs from the pos_embed (84x84 -> 6x6 from 4x4): the usual
    # real-world case (e.g. 224 input on the 518-trained 37x37 embedding).
    dict(name="d_square_resized", embed_dim=32, depth=2, num_heads=2, regs=0, pos_grid=4,
         hw=(84, 84), batch=1, ffn_layer="mlp"),
    # (e) the trap of the skip test `npatch == N and w == h`: 56x126 gives 4x9 = 36 patches,
    # the same count as the 6x6 pos_embed, but it is not square, so it IS interpolated.
    dict(name="e_same_count_rect", embed_dim=32, depth=2, num_heads=2, regs=1, pos_grid=6,
         hw=(56, 126), batch=1, ffn_layer="mlp"),
    # (f) SwiGLU FFN (ffn_layer="swiglufused", what the published ViT-g/14 uses): tensors
    # blocks.{i}.mlp.w12 / w3, hidden (int(4*D*2/3)+7)//8*8.
    dict(name="f_swiglu", embed_dim=48, depth=2, num_heads=3, regs=0, pos_grid=4,
         hw=(70, 42), batch=1, ffn_layer="swiglufused"),
]

# Random weight scheme: nothing is an identity or a zero.
LINEAR_STD_GAIN = 1.0  # weights ~ N(0, gain/fan_in): unit-variance activations
BIAS_STD = 0.2
NORM_WEIGHT_RANGE = (0.5, 1.5)  # LayerNorm gains uniform in this range
NORM_BIAS_STD = 0.2
LAYERSCALE_ABS_RANGE = (0.2, 1.2)  # |gamma| uniform, random sign
TOKEN_STD = 1.0  # cls_token, register_tokens, mask_token, pos_embed


def randomize_(model: torch.nn.Module, gen: torch.Generator) -> None:
    with torch.no_grad():
        for name, p in model.named_parameters():
            def normal(std):
                return torch.randn(p.shape, generator=gen) * std

            def uniform(lo, hi):
                return lo + (hi - lo) * torch.rand(p.shape, generator=gen)

            # LayerNorm parameters: norm.*, blocks.{i}.norm1.*, blocks.{i}.norm2.*
            is_norm = "." in name and name.rsplit(".", 1)[0].split(".")[-1].startswith("norm")
            if name.endswith(("ls1.gamma", "ls2.gamma")):
                sign = torch.where(torch.rand(p.shape, generator=gen) < 0.5, -1.0, 1.0)
                v = sign * uniform(*LAYERSCALE_ABS_RANGE)
            elif is_norm and name.endswith(".weight"):
                v = uniform(*NORM_WEIGHT_RANGE)
            elif is_norm and name.endswith(".bias"):
                v = normal(NORM_BIAS_STD)
            elif name.endswith(".weight"):
                fan_in = math.prod(p.shape[1:])
                v = normal(math.sqrt(LINEAR_STD_GAIN / fan_in))
            elif name.endswith(".bias"):
                v = normal(BIAS_STD)
            elif name in ("cls_token", "register_tokens", "mask_token", "pos_embed"):
                v = normal(TOKEN_STD)
            else:
                raise RuntimeError(f"no randomisation rule for parameter {name}")
            p.copy_(v)


def run_case(case: dict, seed: int, out_dir: str, prov: dict) -> str:
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    m = case["pos_grid"]
    model = dc.build_official(
        embed_dim=case["embed_dim"],
        depth=case["depth"],
        num_heads=case["num_heads"],
        img_size=m * dc.PATCH_SIZE,
        num_register_tokens=case["regs"],
        ffn_layer=case["ffn_layer"],
        init_values=dc.HUB_LAYERSCALE_INIT,
    )
    assert model.interpolate_offset == dc.INTERPOLATE_OFFSET
    assert model.interpolate_antialias is dc.INTERPOLATE_ANTIALIAS
    randomize_(model, gen)
    h, w = case["hw"]
    b = case["batch"]
    r = case["regs"]
    x = torch.randn(b, 3, h, w, generator=gen)
    gh, gw = h // dc.PATCH_SIZE, w // dc.PATCH_SIZE

    captured = {}
    hooks = [
        blk.register_forward_hook(lambda mod, inp, out, i=i: captured.__setitem__(i, out.detach().clone()))
        for i, blk in enumerate(model.blocks)
    ]
    with torch.no_grad():
        embed = model.prepare_tokens_with_masks(x)
        # interpolate_pos_encoding only reads the token count and width of its first argument.
        pos = model.interpolate_pos_encoding(torch.zeros(1, 1 + gh * gw, case["embed_dim"]), h, w)
        feats = model.forward_features(x)
        inter = model.get_intermediate_layers(x, n=list(range(case["depth"])), norm=True,
                                              return_class_token=True)
    for hk in hooks:
        hk.remove()
    blocks = [captured[i] for i in range(case["depth"])]

    # Consistency of what we captured with the official outputs (exact: same ops, same order).
    assert torch.equal(blocks[-1], feats["x_prenorm"]), "last block output != x_prenorm"
    for i, (patch, cls) in enumerate(inter):
        nb = model.norm(blocks[i])
        assert torch.equal(nb[:, 1 + r:], patch) and torch.equal(nb[:, 0], cls), f"block {i}"
    pos = pos[0]
    skipped = gh * gw == m * m and h == w
    assert skipped == torch.equal(pos, model.pos_embed.detach()[0])

    sd = {k: v.detach().clone().contiguous() for k, v in model.state_dict().items()}
    cfg = dc.infer_config(sd, num_heads=case["num_heads"])

    # Our own float64 reading of the architecture against the official f32 result: checks the
    # pos-embed interpolation formula (documented in dinov2_common.bicubic_pos_embed_f64) and
    # tells which relative error a correct f32 port can reach on this case.
    pos64 = dc.bicubic_pos_embed_f64(model.pos_embed, gh, gw)
    pos_err = ((pos64 - pos.double()).abs().max() / pos64.abs().max()).item()
    assert pos_err < 1e-5, f"pos_embed interpolation formula mismatch: {pos_err}"
    blocks64, normed64 = dc.reference_forward_f64(sd, cfg, x)
    errs = []
    for got, want in zip(blocks + [torch.cat([feats["x_norm_clstoken"][:, None],
                                              feats["x_norm_regtokens"],
                                              feats["x_norm_patchtokens"]], 1)],
                         blocks64 + [normed64]):
        errs.append(((got.double() - want).abs().max() / want.abs().max()).item())
    f64_err = max(errs)
    assert f64_err < 1e-4, f"official f32 vs own f64 forward: {errs}"

    gem = dc.gem_l2(feats["x_norm_patchtokens"])
    cls_l2 = dc.l2n(feats["x_norm_clstoken"])

    tensors = dict(sd)
    tensors["input"] = x
    tensors["out.embed"] = embed
    tensors["out.pos_embed"] = pos
    for i, t in enumerate(blocks):
        tensors[f"out.blocks.{i}"] = t
    tensors["out.x_norm_clstoken"] = feats["x_norm_clstoken"]
    if r:
        tensors["out.x_norm_regtokens"] = feats["x_norm_regtokens"]
    tensors["out.x_norm_patchtokens"] = feats["x_norm_patchtokens"]
    tensors["out.gem"] = gem.float()
    tensors["out.cls_l2"] = cls_l2.float()
    tensors = {k: v.detach().float().contiguous() for k, v in tensors.items()}

    meta = {
        "case": case["name"],
        "embed_dim": case["embed_dim"],
        "depth": case["depth"],
        "num_heads": case["num_heads"],
        "head_dim": case["embed_dim"] // case["num_heads"],
        "patch_size": dc.PATCH_SIZE,
        "img_size": m * dc.PATCH_SIZE,
        "pos_embed_grid": m,
        "num_register_tokens": r,
        "mlp_ratio": 4.0,
        "ffn_layer": case["ffn_layer"],
        "ffn_hidden": cfg["ffn_hidden"],
        "interpolate_offset": model.interpolate_offset,
        "interpolate_antialias": model.interpolate_antialias,
        "pos_embed_interpolated": not skipped,
        "layer_norm_eps": dc.LAYER_NORM_EPS,
        "gelu": "erf",
        "block_chunks": 0,
        "qkv_bias": True,
        "layerscale_init": dc.HUB_LAYERSCALE_INIT,
        "weights": (
            "random after construction: linear/conv W ~ N(0, 1/fan_in), biases ~ N(0, 0.2^2), "
            "LayerNorm gains ~ U(0.5, 1.5), LayerNorm biases ~ N(0, 0.2^2), LayerScale gammas "
            "+-U(0.2, 1.2), cls/register/mask tokens and pos_embed ~ N(0, 1)"
        ),
        "batch": b,
        "input_hw": [h, w],
        "grid_hw": [gh, gw],
        "gem_p": dc.GEM_P,
        "gem_eps": dc.GEM_EPS,
        "gem_and_l2_computed_in": "float64 from the f32 tokens",
        "max_rel_err_official_f32_vs_f64": f64_err,
        "seed": seed,
        "torch_version": torch.__version__,
        **prov,
    }
    path = os.path.join(out_dir, f"dinov2_{case['name']}.safetensors")
    save_file(tensors, path, metadata={"config": json.dumps(meta, sort_keys=True)})

    back = load_file(path)
    assert back.keys() == tensors.keys()
    for k, v in tensors.items():
        assert torch.equal(back[k], v), f"reload mismatch in {k}"
    print(f"{path}: {len(tensors)} tensors, {os.path.getsize(path)} bytes, grid {gh}x{gw} "
          f"from {m}x{m}{' (skipped)' if skipped else ''}, f32-vs-f64 rel {f64_err:.2e}")
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    here = os.path.dirname(os.path.abspath(__file__))
    ap.add_argument("--out", default=os.path.join(here, "..", "tests", "fixtures"))
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ap.add_argument("--only", nargs="*", help="case names to build (default: all)")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    torch.set_num_threads(1)
    prov = dc.dinov2_provenance()
    for i, case in enumerate(CASES):
        if args.only and case["name"] not in args.only:
            continue
        run_case(case, args.seed + i, args.out, prov)


if __name__ == "__main__":
    main()
