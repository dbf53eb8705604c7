#!/usr/bin/env python3
"""Tests of convert.py on random state_dicts in both layouts. Run: python3 weights-tools/test_convert.py

The official side is always the official DinoVisionTransformer (dinov2 package) with random
weights. The Hugging Face side is produced two ways: by this file's own official->HF renaming
(Hub file names), and, when `transformers` is installed, by transformers itself (loading those
files, and saving its own randomly initialised Dinov2Model / Dinov2WithRegistersModel), with the
forward passes of both implementations compared.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import unittest
from functools import partial

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import torch  # noqa: E402
from safetensors.torch import load_file, save_file  # noqa: E402

import convert  # noqa: E402
import dinov2_common as dc  # noqa: E402

try:
    import transformers  # noqa: F401

    HAVE_TRANSFORMERS = True
except ImportError:  # pragma: no cover
    HAVE_TRANSFORMERS = False


def random_official(seed, embed_dim=32, depth=2, num_heads=2, regs=0, grid=4, ffn_layer="mlp",
                    block_chunks=0):
    """Official model with every parameter random (so a wrong mapping cannot go unnoticed)."""
    vits, block_mod, attn_mod = dc.import_official()
    model = vits.DinoVisionTransformer(
        img_size=grid * dc.PATCH_SIZE, patch_size=dc.PATCH_SIZE, embed_dim=embed_dim, depth=depth,
        num_heads=num_heads, mlp_ratio=4, ffn_layer=ffn_layer, init_values=1.0,
        block_fn=partial(block_mod.NestedTensorBlock, attn_class=attn_mod.MemEffAttention),
        block_chunks=block_chunks, num_register_tokens=regs,
        interpolate_offset=dc.INTERPOLATE_OFFSET, interpolate_antialias=dc.INTERPOLATE_ANTIALIAS,
    ).eval()
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            scale = 1.0 / math.sqrt(math.prod(p.shape[1:])) if p.dim() >= 2 and "token" not in name \
                and "pos_embed" not in name else 0.5
            p.copy_(torch.randn(p.shape, generator=g) * scale + (1.0 if "norm" in name and name.endswith("weight") else 0.0))
    return model


def official_to_hf_hub_names(sd: dict) -> dict:
    """Official -> Hugging Face names as stored in Hub files (written independently of
    convert.py's table, from the transformers modeling code)."""
    out = {}
    for k, v in sd.items():
        if k == "cls_token":
            out["embeddings.cls_token"] = v
        elif k == "mask_token":
            out["embeddings.mask_token"] = v
        elif k == "pos_embed":
            out["embeddings.position_embeddings"] = v
        elif k == "register_tokens":
            out["embeddings.register_tokens"] = v
        elif k.startswith("patch_embed.proj."):
            out["embeddings.patch_embeddings.projection." + k.split(".")[-1]] = v
        elif k.startswith("norm."):
            out["layernorm." + k.split(".")[-1]] = v
        else:
            _, i, rest = k.split(".", 2)
            pre = f"encoder.layer.{i}."
            kind = rest.split(".")[-1]
            if rest.startswith("attn.qkv."):
                q, kk, vv = v.chunk(3, 0)
                out[pre + "attention.attention.query." + kind] = q
                out[pre + "attention.attention.key." + kind] = kk
                out[pre + "attention.attention.value." + kind] = vv
            elif rest.startswith("attn.proj."):
                out[pre + "attention.output.dense." + kind] = v
            elif rest == "ls1.gamma":
                out[pre + "layer_scale1.lambda1"] = v
            elif rest == "ls2.gamma":
                out[pre + "layer_scale2.lambda1"] = v
            elif rest.startswith("mlp.w12."):
                out[pre + "mlp.weights_in." + kind] = v
            elif rest.startswith("mlp.w3."):
                out[pre + "mlp.weights_out." + kind] = v
            else:  # norm1, norm2, mlp.fc1, mlp.fc2 keep their names
                out[pre + rest] = v
    return out


def hf_config_dict(embed_dim, depth, num_heads, grid, regs, swiglu):
    return {
        "model_type": "dinov2_with_registers" if regs else "dinov2",
        "hidden_size": embed_dim, "num_hidden_layers": depth, "num_attention_heads": num_heads,
        "mlp_ratio": 4, "image_size": grid * dc.PATCH_SIZE, "patch_size": dc.PATCH_SIZE,
        "num_register_tokens": regs, "use_swiglu_ffn": swiglu, "layer_norm_eps": 1e-6,
        "hidden_act": "gelu", "layerscale_value": 1.0, "qkv_bias": True,
    }


class ConvertTest(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.dir = self.tmp.name

    def tearDown(self):
        self.tmp.cleanup()

    def path(self, name):
        return os.path.join(self.dir, name)

    def assert_same_tensors(self, got: dict, want: dict, dtype=torch.float32):
        self.assertEqual(sorted(got), sorted(want))
        for k in want:
            self.assertEqual(got[k].dtype, dtype, k)
            self.assertTrue(torch.equal(got[k], want[k].to(dtype)), f"tensor {k} differs")

    # ---------------------------------------------------------------- official layout

    def test_official_flat_f32_and_f16(self):
        model = random_official(1, regs=4)
        sd = model.state_dict()
        torch.save(sd, self.path("in.pth"))
        cfg = convert.convert(self.path("in.pth"), self.path("out.safetensors"), "f32", num_heads=2, quiet=True)
        self.assertEqual((cfg["embed_dim"], cfg["depth"], cfg["num_heads"], cfg["num_register_tokens"],
                          cfg["pos_embed_grid"], cfg["ffn_layer"], cfg["ffn_hidden"]),
                         (32, 2, 2, 4, 4, "mlp", 128))
        got = load_file(self.path("out.safetensors"))
        self.assert_same_tensors(got, sd)
        # the converted weights load strictly into the official model and give the same output
        model2 = random_official(2, regs=4)
        model2.load_state_dict(got, strict=True)
        x = torch.randn(1, 3, 42, 70, generator=torch.Generator().manual_seed(3))
        with torch.no_grad():
            self.assertTrue(torch.equal(model(x), model2(x)))
        convert.convert(self.path("in.pth"), self.path("out16.safetensors"), "f16", num_heads=2, quiet=True)
        self.assert_same_tensors(load_file(self.path("out16.safetensors")), sd, torch.float16)
        meta = json.loads(self._metadata(self.path("out16.safetensors"))["config"])
        self.assertEqual(meta["dtype"], "f16")
        self.assertEqual(meta["num_register_tokens"], 4)

    def _metadata(self, p):
        from safetensors import safe_open

        with safe_open(p, "pt") as f:
            return f.metadata()

    def test_published_configurations(self):
        """The published S/B/L/g (with and without registers), built on the meta device
        (shapes only), are recognised with the right heads and FFN."""
        want = {"vits14": (384, 12, 6, "mlp", 1536), "vitb14": (768, 12, 12, "mlp", 3072),
                "vitl14": (1024, 24, 16, "mlp", 4096), "vitg14": (1536, 40, 24, "swiglufused", 4096)}
        for name, (d, depth, heads, ffn, hidden) in want.items():
            for regs in (0, 4):
                with self.subTest(name=name, regs=regs), torch.device("meta"):
                    sd = dc.build_published(name, num_register_tokens=regs).state_dict()
                    cfg = dc.infer_config(sd)
                    convert.validate(sd, cfg)
                    self.assertEqual((cfg["embed_dim"], cfg["depth"], cfg["num_heads"], cfg["ffn_layer"],
                                      cfg["ffn_hidden"], cfg["num_register_tokens"], cfg["pos_embed_grid"]),
                                     (d, depth, heads, ffn, hidden, regs, 37))

    def test_default_heads_is_width_over_64(self):
        sd = random_official(4, embed_dim=128, num_heads=2).state_dict()
        torch.save(sd, self.path("in.pth"))
        cfg = convert.convert(self.path("in.pth"), self.path("o.safetensors"), quiet=True)
        self.assertEqual(cfg["num_heads"], 2)
        sd = random_official(4, embed_dim=32, num_heads=2).state_dict()
        torch.save(sd, self.path("in2.pth"))
        with self.assertRaisesRegex(ValueError, "multiple of 64"):
            convert.convert(self.path("in2.pth"), self.path("o2.safetensors"), quiet=True)

    def test_wrapped_checkpoints(self):
        sd = random_official(5, regs=0).state_dict()
        for key in ("model", "state_dict"):
            torch.save({key: sd, "epoch": 7}, self.path(f"{key}.pth"))
            convert.convert(self.path(f"{key}.pth"), self.path(f"{key}.safetensors"), num_heads=2, quiet=True)
            self.assert_same_tensors(load_file(self.path(f"{key}.safetensors")), sd)

    def test_training_teacher_chunked_with_heads(self):
        # A DINOv2 training checkpoint: {"teacher": {"backbone.blocks.{c}.{i}...", "dino_head..."}}
        chunked = random_official(6, depth=4, regs=4, block_chunks=2)
        csd = chunked.state_dict()
        self.assertIn("blocks.1.2.norm1.weight", csd)  # chunk 1 holds blocks 2 and 3
        teacher = {"backbone." + k: v for k, v in csd.items()}
        teacher["dino_head.mlp.0.weight"] = torch.randn(8, 32)
        teacher["ibot_head.last_layer.weight_g"] = torch.randn(8, 1)
        torch.save({"teacher": teacher, "iteration": 3}, self.path("train.pth"))
        cfg = convert.convert(self.path("train.pth"), self.path("t.safetensors"), num_heads=2, quiet=True)
        self.assertEqual(cfg["depth"], 4)
        got = load_file(self.path("t.safetensors"))
        flat = random_official(7, depth=4, regs=4, block_chunks=0)
        flat.load_state_dict(got, strict=True)
        x = torch.randn(2, 3, 56, 84, generator=torch.Generator().manual_seed(8))
        with torch.no_grad():
            a, b = chunked.forward_features(x), flat.forward_features(x)
        self.assertTrue(torch.equal(a["x_norm_patchtokens"], b["x_norm_patchtokens"]))

    def test_swiglu_official(self):
        sd = random_official(9, embed_dim=48, num_heads=3, ffn_layer="swiglufused").state_dict()
        torch.save(sd, self.path("g.pth"))
        cfg = convert.convert(self.path("g.pth"), self.path("g.safetensors"), num_heads=3, quiet=True)
        self.assertEqual((cfg["ffn_layer"], cfg["ffn_hidden"]), ("swiglufused", 128))
        self.assert_same_tensors(load_file(self.path("g.safetensors")), sd)

    # ---------------------------------------------------------------- errors

    def test_errors_name_the_tensor(self):
        base = random_official(10, regs=4).state_dict()
        cases = [
            ("missing", {k: v for k, v in base.items() if k != "blocks.1.norm2.bias"},
             r"missing tensor 'blocks\.1\.norm2\.bias' \(expected shape \[32\]\)"),
            ("shape", dict(base, **{"blocks.0.attn.proj.weight": torch.zeros(32, 31)}),
             r"tensor 'blocks\.0\.attn\.proj\.weight': expected shape \[32, 32\], found \[32, 31\]"),
            ("extra", dict(base, **{"blocks.0.attn.extra": torch.zeros(3)}),
             r"unexpected tensor 'blocks\.0\.attn\.extra'"),
            ("regs", dict(base, **{"register_tokens": torch.zeros(1, 4, 30)}),
             r"tensor 'register_tokens': expected shape \[1, 4, 32\], found \[1, 4, 30\]"),
        ]
        for name, sd, pattern in cases:
            with self.subTest(name):
                torch.save(sd, self.path(f"{name}.pth"))
                with self.assertRaisesRegex(convert.ConvertError, pattern):
                    convert.convert(self.path(f"{name}.pth"), self.path(f"{name}.safetensors"),
                                    num_heads=2, quiet=True)
                self.assertFalse(os.path.exists(self.path(f"{name}.safetensors")))
        hf = official_to_hf_hub_names(base)
        del hf["encoder.layer.1.attention.attention.key.bias"]
        save_file(hf, self.path("model.safetensors"))
        with self.assertRaisesRegex(convert.ConvertError, r"encoder\.layer\.1\.attention\.attention\.\*\.bias: missing \['key'\]"):
            convert.convert(self.path("model.safetensors"), self.path("x.safetensors"), num_heads=2, quiet=True)
        torch.save([1, 2], self.path("list.pth"))
        with self.assertRaisesRegex(convert.ConvertError, "not a state_dict"):
            convert.convert(self.path("list.pth"), self.path("y.safetensors"), quiet=True)

    def test_cli(self):
        sd = random_official(11, embed_dim=64, num_heads=1).state_dict()
        torch.save(sd, self.path("c.pth"))
        script = os.path.join(HERE, "convert.py")
        r = subprocess.run([sys.executable, script, self.path("c.pth"), self.path("c.safetensors"), "--dtype", "f16"],
                           capture_output=True, text=True)
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertIn('"depth": 2', r.stdout)
        self.assertIn("reload check passed", r.stdout)
        del sd["norm.bias"]
        torch.save(sd, self.path("bad.pth"))
        r = subprocess.run([sys.executable, script, self.path("bad.pth"), self.path("bad.safetensors")],
                           capture_output=True, text=True)
        self.assertEqual(r.returncode, 1)
        self.assertIn("missing tensor 'norm.bias'", r.stderr)

    # ---------------------------------------------------------------- Hugging Face layout

    def _write_hf_dir(self, name, hf_sd, cfg, fmt="safetensors"):
        d = self.path(name)
        os.makedirs(d)
        if fmt == "safetensors":
            save_file({k: v.contiguous() for k, v in hf_sd.items()}, os.path.join(d, "model.safetensors"))
        else:
            torch.save(hf_sd, os.path.join(d, "pytorch_model.bin"))
        with open(os.path.join(d, "config.json"), "w") as f:
            json.dump(cfg, f)
        return d

    def test_hf_hub_names_round_trip(self):
        for regs, ffn, fmt, prefix in [(0, "mlp", "safetensors", ""), (4, "mlp", "bin", ""),
                                       (4, "swiglufused", "safetensors", "dinov2.")]:
            with self.subTest(regs=regs, ffn=ffn, fmt=fmt):
                d_, h_ = (48, 3) if ffn != "mlp" else (32, 2)
                sd = random_official(12 + regs, embed_dim=d_, num_heads=h_, regs=regs, ffn_layer=ffn).state_dict()
                hf = {prefix + k: v for k, v in official_to_hf_hub_names(sd).items()}
                if prefix:
                    hf["classifier.weight"] = torch.randn(10, 2 * d_)  # Dinov2ForImageClassification head
                d = self._write_hf_dir(f"hf_{regs}_{ffn}_{fmt}", hf,
                                       hf_config_dict(d_, 2, h_, 4, regs, ffn != "mlp"), fmt)
                cfg = convert.convert(d, self.path(f"o_{regs}_{ffn}_{fmt}.safetensors"), quiet=True)
                self.assertEqual(cfg["num_heads"], h_)  # read from config.json
                self.assert_same_tensors(load_file(self.path(f"o_{regs}_{ffn}_{fmt}.safetensors")), sd)

    def test_hf_config_mismatch(self):
        sd = random_official(20).state_dict()
        d = self._write_hf_dir("bad", official_to_hf_hub_names(sd), hf_config_dict(32, 3, 2, 4, 0, False))
        with self.assertRaisesRegex(convert.ConvertError, "num_hidden_layers = 3 but the tensors say 2"):
            convert.convert(d, self.path("bad.safetensors"), quiet=True)

    @unittest.skipUnless(HAVE_TRANSFORMERS, "transformers not installed")
    def test_transformers_round_trip(self):
        """official sd -> Hub-named files -> transformers loads them (no missing/unexpected keys)
        and computes what the official model computes -> transformers saves -> convert.py ->
        bit-identical to the official sd."""
        from transformers import Dinov2Model, Dinov2WithRegistersModel

        for regs, ffn in [(0, "mlp"), (4, "mlp"), (4, "swiglufused")]:
            with self.subTest(regs=regs, ffn=ffn):
                d_, h_ = (48, 3) if ffn != "mlp" else (32, 2)
                official = random_official(30 + regs, embed_dim=d_, num_heads=h_, regs=regs, ffn_layer=ffn)
                sd = official.state_dict()
                cfgd = hf_config_dict(d_, 2, h_, 4, regs, ffn != "mlp")
                d = self._write_hf_dir(f"t_{regs}_{ffn}", official_to_hf_hub_names(sd), cfgd)
                cls = Dinov2WithRegistersModel if regs else Dinov2Model
                hf_model, info = cls.from_pretrained(d, output_loading_info=True)
                hf_model.eval()
                self.assertFalse(info["missing_keys"])
                self.assertFalse(info["unexpected_keys"])
                self.assertFalse(info["mismatched_keys"])
                x = torch.randn(2, 3, 56, 56, generator=torch.Generator().manual_seed(31))  # grid matches
                with torch.no_grad():
                    want = official.forward_features(x)
                    got = hf_model(pixel_values=x).last_hidden_state
                self.assertLess((got[:, 0] - want["x_norm_clstoken"]).abs().max().item(), 1e-4)
                self.assertLess((got[:, 1 + regs:] - want["x_norm_patchtokens"]).abs().max().item(), 1e-4)
                d2 = self.path(f"t2_{regs}_{ffn}")
                hf_model.save_pretrained(d2)
                convert.convert(d2, self.path(f"t_{regs}_{ffn}.safetensors"), quiet=True)
                self.assert_same_tensors(load_file(self.path(f"t_{regs}_{ffn}.safetensors")), sd)

    @unittest.skipUnless(HAVE_TRANSFORMERS, "transformers not installed")
    def test_transformers_own_random_model(self):
        """A model transformers initialised itself (its names, its layout) converts to weights the
        official architecture loads strictly and with which it computes the same features."""
        from transformers import Dinov2WithRegistersConfig, Dinov2WithRegistersModel

        torch.manual_seed(40)
        c = Dinov2WithRegistersConfig(hidden_size=32, num_hidden_layers=2, num_attention_heads=2,
                                      image_size=56, patch_size=14, num_register_tokens=4,
                                      layerscale_value=0.7)
        hf_model = Dinov2WithRegistersModel(c).eval()
        with torch.no_grad():  # HF init leaves biases 0 and norms 1: make them random too
            for n, p in hf_model.named_parameters():
                if p.dim() == 1:
                    p.add_(0.3 * torch.randn_like(p))
        hf_model.save_pretrained(self.path("own"))
        convert.convert(self.path("own"), self.path("own.safetensors"), quiet=True)
        official = random_official(41, regs=4)
        official.load_state_dict(load_file(self.path("own.safetensors")), strict=True)
        x = torch.randn(1, 3, 56, 56, generator=torch.Generator().manual_seed(42))
        with torch.no_grad():
            want = hf_model(pixel_values=x).last_hidden_state
            got = official.forward_features(x)
        self.assertLess((got["x_norm_clstoken"] - want[:, 0]).abs().max().item(), 1e-4)
        self.assertLess((got["x_norm_patchtokens"] - want[:, 5:]).abs().max().item(), 1e-4)

    @unittest.skipUnless(HAVE_TRANSFORMERS, "transformers not installed")
    def test_transformers_in_memory_names(self):
        """transformers >= 5 holds q/k/v_proj, o_proj, gate/up/down_proj in memory (it renames
        back to the Hub names only in save_pretrained): a raw state_dict dump converts too."""
        from transformers import Dinov2WithRegistersConfig, Dinov2WithRegistersModel

        torch.manual_seed(50)
        c = Dinov2WithRegistersConfig(hidden_size=48, num_hidden_layers=2, num_attention_heads=3,
                                      image_size=56, patch_size=14, num_register_tokens=4,
                                      use_swiglu_ffn=True, layerscale_value=0.5)
        hf_model = Dinov2WithRegistersModel(c).eval()
        with torch.no_grad():
            for n, p in hf_model.named_parameters():
                if p.dim() == 1:
                    p.add_(0.3 * torch.randn_like(p))
        raw = hf_model.state_dict()
        if not any(".q_proj." in k for k in raw):
            self.skipTest("this transformers version keeps the Hub names in memory")
        self.assertTrue(any(".gate_proj." in k for k in raw))
        d = self._write_hf_dir("mem", {k: v.clone() for k, v in raw.items()}, c.to_dict())
        convert.convert(d, self.path("mem.safetensors"), quiet=True)
        official = random_official(51, embed_dim=48, num_heads=3, regs=4, ffn_layer="swiglufused")
        official.load_state_dict(load_file(self.path("mem.safetensors")), strict=True)
        x = torch.randn(1, 3, 56, 56, generator=torch.Generator().manual_seed(52))
        with torch.no_grad():
            want = hf_model(pixel_values=x).last_hidden_state
            got = official.forward_features(x)
        self.assertLess((got["x_norm_clstoken"] - want[:, 0]).abs().max().item(), 1e-4)
        self.assertLess((got["x_norm_patchtokens"] - want[:, 5:]).abs().max().item(), 1e-4)


if __name__ == "__main__":
    unittest.main(verbosity=2)
