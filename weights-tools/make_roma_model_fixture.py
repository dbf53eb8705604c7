#!/usr/bin/env python3
"""Writes tests/fixtures/roma_model.safetensors: the end-to-end parity fixture of scc-loc's
MINIMA-RoMa matcher (src/matching/roma/model.rs, `RomaMatcher::match_images`).

Reference: LSXI7/RoMa_minima's romatch (the copy MINIMA and SCC-Loc run; pass its checkout with
--romatch-src, e.g. `git clone https://github.com/LSXI7/RoMa_minima`, commit 1b807e62 was used).
The pip `romatch` differs from it (GP solve, ConvRefiner signature, RegressionMatcher options),
so the script refuses to run on the pip package. The model is a `RegressionMatcher` assembled
exactly as `model_zoo/roma_models.py: roma_model` assembles it (TransformerDecoder of MemEffAttention
Blocks with 8 heads, is_classifier, pos_enc=False; GP with CosKernel T=0.2, fourier basis,
no_cov; five ConvRefiners, depthwise 5x5, displacement embedding, local correlation in the other
image at strides 16, 8, 4; 1x1 conv + BatchNorm projections; Decoder(detach=True, scales
16..1); CNNandDinov2 with VGG19; symmetric=True, attenuate_cert=True, upsample_preds=True with
`upsample_res` = the fine size), with these reduced widths:

  VGG19-BN          torchvision make_layers at 1/32 width: 2, 4, 8, 16 channels at strides 1..8
  DINOv2            romatch's own DinoVisionTransformer (patch 14, MemEffAttention blocks,
                    init_values 1.0, mlp FFN, block_chunks 0) with embed 16, depth 2, 2 heads,
                    img_size 70 (5x5 positional grid, so it is interpolated), built in place of
                    `vit_large` (monkeypatched in romatch.models.transformer)
  proj              16: 16->16, 8: 16->8, 4: 8->8, 2: 4->4, 1: 2->3
  GP / decoder      gp_dim 16, decoder dim 16+16 = 32, 8 heads (head dim 4), 2 blocks,
                    cls_to_coord_res 10 (101 outputs)
  refiners          16: 2*16+8+(2*3+1)^2 = 89 ch, radius 3 | 8: 2*8+4+(2*2+1)^2 = 45, radius 2 |
                    4: 2*8+4+(2*1+1)^2 = 29, radius 1 | 2: 2*4+4 = 12 | 1: 2*3+2 = 8;
                    1 hidden block each (the full model: radii 7, 3, 2 and 8 hidden blocks)
  resolution        coarse 56x112 (h x w, multiples of 14 and 8), fine 64x96

The one patch of reference code: `CNNandDinov2.forward` reshapes the DINOv2 patch tokens with a
hard-coded 1024 channels; the fixture's encoder class overrides forward only to use the small
ViT's width there (VGG pyramid, `forward_features(x)["x_norm_patchtokens"]` to NCHW, nothing
else). Weights are random, and so are every BatchNorm's affine parameters and running statistics
(eval mode) and every LayerNorm's gain and bias; the refiners' out_conv weights are scaled up
(x OUT_CONV_SCALE) so that about 5 % of the fine warp leaves [-1, 1] and the zero-certainty rule
is exercised.
The whole state_dict is folded by weights-tools/convert_roma.py (`fold`, after `validate` of
its layout), f32.

Inputs are two 8-bit RGB images of different sizes (A 101x120 to be downsampled, B 41x53 to be
upsampled: PIL's antialiased and plain bicubic paths), random smooth textures. The reference
run is `RegressionMatcher.match(PIL A, PIL B, device="cpu")` (f32 on the CPU: romatch enables
autocast only on CUDA), with hooks recording the stages. Tensors in the file:

  encoder.cnn.layers.*, decoder.*     the folded matcher weights (convert_roma layout)
  dinov2.*                            the ViT under the official DINOv2 names, prefixed "dinov2."
  image.a, image.b                    [3, H, W] u8 planar RGB inputs
  prep.coarse, prep.fine              [2, 3, h, w] u8: PIL-resized A then B (the 8-bit images
                                      the reference feeds to ToTensor + Normalize)
  coarse.feat.{1,2,4,8,16}            the coarse pass's pyramid of the batch [A; B]
  coarse.gm.flow, coarse.gm.certainty the stride-16 global match (cls_to_flow_refine of the
                                      embedding decoder's anchor logits; certainty logits)
  coarse.{16,8,4,2,1}.flow/.certainty the decoder's corresps (symmetric batch: A->B, B->A)
  fine.{8,4,2,1}.flow/.certainty      the fine (upsample) pass
  out.warp [h, 2w, 4], out.certainty [h, 2w]   what match() returns (fine size)

Needs torch, torchvision, einops, safetensors, PIL. Run:
  python3 weights-tools/make_roma_model_fixture.py --romatch-src PATH/RoMa_minima [--out PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import types
from functools import partial

import numpy as np
import torch
import torch.nn as nn
import torchvision.models as tvm
from PIL import Image
from safetensors.torch import save_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import convert_roma  # noqa: E402
import roma_fixture_common  # noqa: E402

VGG_CFG = [2, 2, "M", 4, 4, "M", 8, 8, 8, 8, "M", 16, 16, 16, 16, "M", 16, 16, 16, 16, "M"]
VIT = dict(embed_dim=16, depth=2, num_heads=2, img_size=70)
PROJ = {"16": (16, 16), "8": (16, 8), "4": (8, 8), "2": (4, 4), "1": (2, 3)}
GP_DIM = 16
DEC_BLOCKS = 2
DEC_HEADS = 8  # roma_models.py: Block(decoder_dim, 8, ...)
CLS_RES = 10
# scale -> (displacement embedding dim, local correlation radius or None)
REFINERS = {"16": (8, 3), "8": (4, 2), "4": (4, 1), "2": (4, None), "1": (2, None)}
HIDDEN_BLOCKS = 1
OUT_CONV_SCALE = 10.0  # random refiners otherwise move the warp by < 1/30 of the image
COARSE = (56, 112)
FINE = (64, 96)
SIZE_A = (101, 120)  # (H, W)
SIZE_B = (41, 53)
# Pyramid levels stored (strides 1 and 2 of the VGG are left out for size; the VGG has its own
# fixture, roma_encoder.safetensors, and every later stage depends on them).
STORED_FEATS = (4, 8, 16)


def import_romatch(src: str):
    sys.path.insert(0, os.path.abspath(src))
    if "kornia" not in sys.modules:
        try:
            import kornia  # noqa: F401
        except ImportError:
            # romatch.utils.utils imports kornia at module level for epipolar helpers that the
            # matcher never calls; an empty module lets it import without the package.
            sys.modules["kornia"] = types.ModuleType("kornia")
    import romatch

    here = os.path.dirname(os.path.abspath(romatch.__file__))
    if not here.startswith(os.path.abspath(src)):
        raise SystemExit(f"romatch imported from {here}, not from --romatch-src {src}")
    return romatch


def small_vit_factory(romatch):
    from romatch.models.transformer.dinov2 import DinoVisionTransformer
    from romatch.models.transformer.layers import MemEffAttention
    from romatch.models.transformer.layers.block import Block

    def small(patch_size=14, **kwargs):
        kwargs["img_size"] = VIT["img_size"]
        return DinoVisionTransformer(patch_size=patch_size, embed_dim=VIT["embed_dim"], depth=VIT["depth"],
                                     num_heads=VIT["num_heads"], mlp_ratio=4,
                                     block_fn=partial(Block, attn_class=MemEffAttention), **kwargs)

    return small


def randomize(module: nn.Module, g: torch.Generator) -> None:
    with torch.no_grad():
        for m in module.modules():
            if isinstance(m, (nn.Conv2d, nn.Linear)):
                fan_in = m.weight[0].numel()
                m.weight.normal_(0.0, 1.0 / fan_in ** 0.5, generator=g)
                if m.bias is not None:
                    m.bias.uniform_(-0.2, 0.2, generator=g)
            elif isinstance(m, nn.BatchNorm2d):
                roma_fixture_common.randomize_batchnorm_(m, g)
            elif isinstance(m, nn.LayerNorm):
                m.weight.uniform_(0.5, 1.5, generator=g)
                m.bias.uniform_(-0.2, 0.2, generator=g)


def build(romatch, seed: int):
    import romatch.models.transformer as rt
    from romatch.models.encoders import CNNandDinov2
    from romatch.models.matcher import GP, ConvRefiner, CosKernel, Decoder, RegressionMatcher
    from romatch.models.transformer import Block, MemEffAttention, TransformerDecoder

    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed + 1)
    small = small_vit_factory(romatch)
    vit = small(init_values=1.0, ffn_layer="mlp", block_chunks=0)
    randomize(vit, g)
    with torch.no_grad():
        for name, p in vit.named_parameters():
            if name in ("cls_token", "pos_embed", "mask_token"):
                p.normal_(0.0, 1.0, generator=g)
            elif name.endswith("gamma"):
                p.uniform_(0.2, 1.2, generator=g)
    dino_sd = {k: v.detach().clone() for k, v in vit.state_dict().items()}

    class Encoder(CNNandDinov2):
        """CNNandDinov2 with the token reshape at the small ViT's width instead of 1024."""

        def forward(self, x, upsample=False):
            b, _, h, w = x.shape
            pyramid = self.cnn(x)
            if not upsample:
                with torch.no_grad():
                    tok = self.dinov2_vitl14[0].forward_features(x)["x_norm_patchtokens"]
                pyramid[16] = tok.permute(0, 2, 1).reshape(b, tok.shape[-1], h // 14, w // 14)
            return pyramid

    saved = rt.vit_large
    rt.vit_large = small
    try:
        encoder = Encoder(cnn_kwargs=dict(pretrained=False, amp=True), amp=True, use_vgg=True,
                          dinov2_weights=dino_sd, amp_dtype=torch.float32)
    finally:
        rt.vit_large = saved
    encoder.cnn.layers = nn.ModuleList(tvm.vgg.make_layers(VGG_CFG, batch_norm=True)[:40])

    dec_dim = GP_DIM + PROJ["16"][1]
    coordinate_decoder = TransformerDecoder(
        nn.Sequential(*[Block(dec_dim, DEC_HEADS, attn_class=MemEffAttention) for _ in range(DEC_BLOCKS)]),
        dec_dim, CLS_RES ** 2 + 1, is_classifier=True, amp=True, pos_enc=False)
    refiners = {}
    for s, (emb, radius) in REFINERS.items():
        c = PROJ[s][1]
        ch = 2 * c + emb + ((2 * radius + 1) ** 2 if radius else 0)
        refiners[s] = ConvRefiner(ch, ch, 2 + 1, kernel_size=5, dw=True, hidden_blocks=HIDDEN_BLOCKS,
                                  displacement_emb="linear", displacement_emb_dim=emb,
                                  local_corr_radius=radius, corr_in_other=True if radius else None,
                                  amp=True, disable_local_corr_grad=True, bn_momentum=0.01)
    gp16 = GP(CosKernel, T=0.2, learn_temperature=False, only_attention=False, gp_dim=GP_DIM,
              basis="fourier", no_cov=True)
    proj = nn.ModuleDict({s: nn.Sequential(nn.Conv2d(i, o, 1, 1), nn.BatchNorm2d(o)) for s, (i, o) in PROJ.items()})
    decoder = Decoder(coordinate_decoder, nn.ModuleDict({"16": gp16}), proj, nn.ModuleDict(refiners),
                      detach=True, scales=["16", "8", "4", "2", "1"], displacement_dropout_p=0.0,
                      gm_warp_dropout_p=0.0)
    matcher = RegressionMatcher(encoder, decoder, h=COARSE[0], w=COARSE[1], upsample_preds=True,
                                symmetric=True, attenuate_cert=True, sample_mode="threshold_balanced")
    matcher.upsample_res = FINE
    randomize(matcher, g)
    with torch.no_grad():
        for r in refiners.values():
            r.out_conv.weight.mul_(OUT_CONV_SCALE)
    return matcher.eval(), dino_sd


def smooth_image(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """[H, W, 3] u8: a few random sinusoids per channel plus noise."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    out = np.zeros((h, w, 3))
    for c in range(3):
        for _ in range(4):
            fx, fy = rng.uniform(-0.3, 0.3, 2)
            out[..., c] += np.sin(fx * xx + fy * yy + rng.uniform(0, 6.3))
    out = 127.5 + 25.0 * out + rng.normal(0, 12.0, (h, w, 3))
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    here = os.path.dirname(os.path.abspath(__file__))
    ap.add_argument("--romatch-src", required=True, help="checkout of LSXI7/RoMa_minima (holds romatch/)")
    ap.add_argument("--out", default=os.path.join(here, "..", "tests", "fixtures", "roma_model.safetensors"))
    ap.add_argument("--seed", type=int, default=20261213)
    a = ap.parse_args()
    romatch = import_romatch(a.romatch_src)
    from romatch.utils.utils import cls_to_flow_refine

    matcher, dino_sd = build(romatch, a.seed)
    rng = np.random.default_rng(a.seed + 2)
    im_a, im_b = smooth_image(rng, *SIZE_A), smooth_image(rng, *SIZE_B)

    rec: dict[str, torch.Tensor] = {}
    passes = []
    enc_fwd, dec_fwd, emb_fwd, sym_fwd = (matcher.encoder.forward, matcher.decoder.forward,
                                          matcher.decoder.embedding_decoder.forward, matcher.forward_symmetric)

    def sym_hook(batch, *args, **kw):
        tag = "fine" if kw.get("upsample") else "coarse"
        x = torch.cat((batch["im_A"], batch["im_B"]))
        mean = torch.tensor([0.485, 0.456, 0.406]).reshape(1, 3, 1, 1)
        std = torch.tensor([0.229, 0.224, 0.225]).reshape(1, 3, 1, 1)
        u8 = torch.round((x * std + mean) * 255.0)
        rec[f"prep.{tag}"] = u8.clamp(0, 255).to(torch.uint8)
        passes.append(tag)
        return sym_fwd(batch, *args, **kw)

    def enc_hook(x, upsample=False):
        pyr = enc_fwd(x, upsample=upsample)
        if not upsample:
            for s, t in pyr.items():
                if s in STORED_FEATS:
                    rec[f"coarse.feat.{s}"] = t.float().contiguous()
        return pyr

    def emb_hook(gp, f, old, scale):
        cls, cert, old = emb_fwd(gp, f, old, scale)
        rec["coarse.gm.flow"] = cls_to_flow_refine(cls).permute(0, 3, 1, 2).float().contiguous()
        rec["coarse.gm.certainty"] = cert.float().contiguous()
        return cls, cert, old

    def dec_hook(*args, **kw):
        corr = dec_fwd(*args, **kw)
        tag = passes[-1]
        for s, d in corr.items():
            if (tag, s) == ("fine", 1):
                continue  # out.warp / out.certainty are this scale, post-processed
            rec[f"{tag}.{s}.flow"] = d["flow"].float().contiguous()
            rec[f"{tag}.{s}.certainty"] = d["certainty"].float().contiguous()
        return corr

    matcher.forward_symmetric = sym_hook
    matcher.encoder.forward = enc_hook
    matcher.decoder.forward = dec_hook
    matcher.decoder.embedding_decoder.forward = emb_hook
    with torch.no_grad():
        warp, cert = matcher.match(Image.fromarray(im_a), Image.fromarray(im_b), device=torch.device("cpu"))
    # The preprocessed images must be exactly 8-bit (PIL output / 255, then Normalize).
    for tag, size in (("coarse", COARSE), ("fine", FINE)):
        ref = np.stack([np.asarray(Image.fromarray(im).resize(size[::-1], Image.BICUBIC)) for im in (im_a, im_b)])
        got = rec[f"prep.{tag}"].permute(0, 2, 3, 1).numpy()
        if not np.array_equal(ref, got):
            raise SystemExit(f"prep.{tag}: the recorded input is not the PIL-resized 8-bit image")

    sd = {k: v.detach() for k, v in matcher.state_dict().items()}
    cfg = convert_roma.infer_config(sd)
    convert_roma.validate(sd, cfg)
    folded, pairs = convert_roma.fold(sd)
    out = {k: v.float().contiguous() for k, v in folded.items() if not k.endswith("num_batches_tracked")}
    for k, v in dino_sd.items():
        out[f"dinov2.{k}"] = v.float().contiguous()
    out["image.a"] = torch.from_numpy(im_a).permute(2, 0, 1).contiguous()
    out["image.b"] = torch.from_numpy(im_b).permute(2, 0, 1).contiguous()
    out.update({k: v.contiguous() for k, v in rec.items()})
    out["out.warp"] = warp.float().contiguous()
    out["out.certainty"] = cert.float().contiguous()
    outside = (cert == 0).float().mean().item()
    meta = {"coarse": COARSE, "fine": FINE, "vgg_cfg": VGG_CFG, "vit": VIT, "proj": PROJ, "gp_dim": GP_DIM,
            "decoder_blocks": DEC_BLOCKS, "decoder_heads": DEC_HEADS, "cls_res": CLS_RES,
            "refiners": REFINERS, "hidden_blocks": HIDDEN_BLOCKS, "seed": a.seed, "torch": torch.__version__,
            "folded_pairs": len(pairs), "fine_flow_outside_fraction": outside, "converter_config": cfg,
            "reference": "LSXI7/RoMa_minima romatch RegressionMatcher.match, roma_model structure at reduced widths"}
    save_file(out, a.out, metadata={"config": json.dumps(meta)})
    print(f"{a.out}: {os.path.getsize(a.out)} bytes; {len(pairs)} BatchNorms folded; "
          f"fine flow outside [-1,1]: {outside:.3f}; warp {list(warp.shape)}")
    for k in sorted(out):
        if not k.startswith(("encoder.", "decoder.", "dinov2.")):
            print(f"  {k} {list(out[k].shape)} {out[k].dtype}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
