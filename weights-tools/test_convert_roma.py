#!/usr/bin/env python3
"""Tests of convert_roma.py. Run: python3 weights-tools/test_convert_roma.py

The reference key layout comes from a module tree built here with torch.nn the way
romatch/models/model_zoo/roma_models.py composes RoMa's RegressionMatcher (VGG19-BN
features[:40] as a ModuleList, proj ModuleDict of Conv1x1+BN, GP pos_conv, TransformerDecoder
blocks + to_out, ConvRefiner block1 / hidden_blocks / out_conv / disp_emb). Its state_dict gives
the names; at full size it is built on the meta device (shapes only), at reduced widths with
random weights and random BatchNorm statistics, and the folded weights are checked numerically
against the module tree's own eval-mode forward.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import unittest

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import torch  # noqa: E402
import torch.nn as nn  # noqa: E402
import torch.nn.functional as F  # noqa: E402
from safetensors import safe_open  # noqa: E402
from safetensors.torch import load_file  # noqa: E402

import convert_roma  # noqa: E402

# torchvision's vgg19_bn configuration "E" (channels, "M" = max-pool), cut at features[:40].
VGG19_CFG = [64, 64, "M", 128, 128, "M", 256, 256, 256, 256, "M", 512, 512, 512, 512, "M"]

FULL = dict(vgg_scale=1.0, dino=1024, proj={"16": 512, "8": 512, "4": 256, "2": 64, "1": 9},
            gp=512, dec_blocks=5, dec_heads=8, cls_res=64, hidden_blocks=8,
            refiners={"16": (128, 7), "8": (64, 3), "4": (32, 2), "2": (16, None), "1": (6, None)})
SMALL = dict(vgg_scale=1 / 16, dino=12, proj={"16": 8, "8": 8, "4": 6, "2": 4, "1": 3},
             gp=8, dec_blocks=2, dec_heads=2, cls_res=4, hidden_blocks=2,
             refiners={"16": (8, 2), "8": (4, 1), "4": (4, 1), "2": (4, None), "1": (2, None)})


class Block(nn.Module):  # pre-norm ViT block without LayerScale, qkv without bias
    def __init__(self, d):
        super().__init__()
        self.norm1 = nn.LayerNorm(d)
        self.attn = nn.Module()
        self.attn.qkv = nn.Linear(d, 3 * d, bias=False)
        self.attn.proj = nn.Linear(d, d)
        self.norm2 = nn.LayerNorm(d)
        self.mlp = nn.Module()
        self.mlp.fc1 = nn.Linear(d, 4 * d)
        self.mlp.fc2 = nn.Linear(4 * d, d)


class Refiner(nn.Module):
    def __init__(self, c, emb, hidden_blocks):
        super().__init__()
        self.block1 = self.block(c)
        self.hidden_blocks = nn.Sequential(*[self.block(c) for _ in range(hidden_blocks)])
        self.out_conv = nn.Conv2d(c, 3, 1)
        self.disp_emb = nn.Conv2d(2, emb, 1)

    @staticmethod
    def block(c):
        return nn.Sequential(nn.Conv2d(c, c, 5, padding=2, groups=c), nn.BatchNorm2d(c, momentum=0.01),
                             nn.ReLU(), nn.Conv2d(c, c, 1))


def build_reference_tree(w: dict) -> nn.Module:
    root = nn.Module()
    root.encoder = nn.Module()
    root.encoder.cnn = nn.Module()
    layers, cin = [], 3
    for v in VGG19_CFG:
        if v == "M":
            layers.append(nn.MaxPool2d(2, 2))
        else:
            c = max(2, int(v * w["vgg_scale"]))
            layers += [nn.Conv2d(cin, c, 3, padding=1), nn.BatchNorm2d(c), nn.ReLU()]
            cin = c
    layers = layers[:40]
    root.encoder.cnn.layers = nn.ModuleList(layers)
    convs = [m for m in layers if isinstance(m, nn.Conv2d)]
    feat = {"8": convs[11].out_channels, "4": convs[7].out_channels, "2": convs[3].out_channels,
            "1": convs[1].out_channels, "16": w["dino"]}
    root.decoder = nn.Module()
    root.decoder.proj = nn.ModuleDict({s: nn.Sequential(nn.Conv2d(feat[s], o, 1), nn.BatchNorm2d(o))
                                       for s, o in w["proj"].items()})
    root.decoder.gps = nn.ModuleDict({"16": nn.Module()})
    root.decoder.gps["16"].pos_conv = nn.Conv2d(2, w["gp"], 1)
    d = w["gp"] + w["proj"]["16"]
    root.decoder.embedding_decoder = nn.Module()
    root.decoder.embedding_decoder.blocks = nn.Sequential(*[Block(d) for _ in range(w["dec_blocks"])])
    root.decoder.embedding_decoder.to_out = nn.Linear(d, w["cls_res"] ** 2 + 1)
    refs = {}
    for s, (emb, radius) in w["refiners"].items():
        c = 2 * w["proj"][s] + emb + ((2 * radius + 1) ** 2 if radius else 0)
        refs[s] = Refiner(c, emb, w["hidden_blocks"])
    root.decoder.conv_refiner = nn.ModuleDict(refs)
    return root


def randomize_(tree: nn.Module, seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in tree.named_parameters():
            p.copy_(torch.randn(p.shape, generator=g) * (0.5 if p.dim() > 1 else 0.3) + (1.0 if p.dim() == 1 and name.endswith("weight") else 0.0))
        for m in tree.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.copy_(torch.randn(m.num_features, generator=g))
                m.running_var.copy_(0.2 + 2 * torch.rand(m.num_features, generator=g))
                m.num_batches_tracked.fill_(1234)
    tree.eval()


class ConvertRomaTest(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()

    def tearDown(self):
        self.tmp.cleanup()

    def path(self, n):
        return os.path.join(self.tmp.name, n)

    def small(self, seed=1):
        tree = build_reference_tree(SMALL)
        randomize_(tree, seed)
        return tree

    def test_full_size_layout_is_recognised(self):
        with torch.device("meta"):
            tree = build_reference_tree(FULL)
        sd = tree.state_dict()
        cfg = convert_roma.infer_config(sd)
        convert_roma.validate(sd, cfg)
        self.assertEqual(cfg["vgg_channels"], [64, 64, 128, 128, 256, 256, 256, 256, 512, 512, 512, 512])
        self.assertEqual({s: r["channels"] for s, r in cfg["refiners"].items()},
                         {"16": 1377, "8": 1137, "4": 569, "2": 144, "1": 24})
        self.assertEqual({s: r["local_corr_radius"] for s, r in cfg["refiners"].items()},
                         {"16": 7, "8": 3, "4": 2, "2": None, "1": None})
        self.assertEqual((cfg["decoder_dim"], cfg["decoder_blocks"], cfg["cls_to_coord_res"]), (1024, 5, 64))
        pairs = convert_roma.bn_conv_pairs(sd)
        self.assertEqual(len(pairs), 62)
        # every BatchNorm of the tree is folded, and into the module right before it
        bn_names = [n for n, m in tree.named_modules() if isinstance(m, nn.BatchNorm2d)]
        self.assertEqual(sorted(bn for _, bn in pairs), sorted(bn_names))
        mods = dict(tree.named_modules())
        for conv, bn in pairs:
            self.assertIsInstance(mods[conv], nn.Conv2d)
            self.assertEqual(mods[conv].out_channels, mods[bn].num_features)

    def test_fold_matches_eval_forward(self):
        tree = self.small()
        sd = tree.state_dict()
        torch.save(sd, self.path("roma.pth"))
        convert_roma.convert(self.path("roma.pth"), self.path("roma.safetensors"), quiet=True)
        got = load_file(self.path("roma.safetensors"))
        self.assertFalse([k for k in got if "running_" in k or "num_batches" in k])
        for conv, bn in convert_roma.bn_conv_pairs(sd):
            self.assertNotIn(bn + ".weight", got)
        g = torch.Generator().manual_seed(2)

        def rel(a, b):
            return ((a - b).abs().max() / b.abs().max()).item()

        # VGG: features for strides 1, 2, 4, 8 (taken before each max-pool)
        x = torch.randn(1, 3, 24, 40, generator=g)
        want, y = {}, x
        with torch.no_grad():
            scale = 1
            for layer in tree.encoder.cnn.layers:
                if isinstance(layer, nn.MaxPool2d):
                    want[scale] = y
                    scale *= 2
                y = layer(y)
            have, y, scale = {}, x, 1
            for i in range(40):
                if i in convert_roma.VGG_POOLS:
                    have[scale] = y
                    scale *= 2
                    y = F.max_pool2d(y, 2, 2)
                elif i in convert_roma.VGG_CONVS:
                    pre = f"encoder.cnn.layers.{i}"
                    y = F.relu(F.conv2d(y, got[pre + ".weight"], got[pre + ".bias"], padding=1))
        self.assertEqual(sorted(have), [1, 2, 4, 8])
        for s in have:
            self.assertLess(rel(have[s], want[s]), 1e-5, f"VGG stride {s}")
        # projections
        for s, seq in tree.decoder.proj.items():
            f = torch.randn(2, seq[0].in_channels, 5, 7, generator=g)
            with torch.no_grad():
                a = seq(f)
            b = F.conv2d(f, got[f"decoder.proj.{s}.0.weight"], got[f"decoder.proj.{s}.0.bias"])
            self.assertLess(rel(b, a), 1e-5, f"proj {s}")
        # refiners: block1 then hidden blocks, each dw5x5+BN -> ReLU -> 1x1
        for s, ref in tree.decoder.conv_refiner.items():
            c = ref.block1[0].in_channels
            f = torch.randn(1, c, 6, 9, generator=g)
            with torch.no_grad():
                a = ref.hidden_blocks(ref.block1(f))
            b = f
            for blk in ["block1"] + [f"hidden_blocks.{j}" for j in range(len(ref.hidden_blocks))]:
                pre = f"decoder.conv_refiner.{s}.{blk}"
                b = F.relu(F.conv2d(b, got[pre + ".0.weight"], got[pre + ".0.bias"], padding=2, groups=c))
                b = F.conv2d(b, got[pre + ".3.weight"], got[pre + ".3.bias"])
            self.assertLess(rel(b, a), 1e-5, f"refiner {s}")
        # everything that is not a folded conv or a BatchNorm is copied bit for bit
        folded = {c for c, _ in convert_roma.bn_conv_pairs(sd)}
        for k, v in sd.items():
            owner = k.rsplit(".", 1)[0]
            if k in got and owner not in folded:
                self.assertTrue(torch.equal(got[k], v), k)
        meta = json.loads(safe_open(self.path("roma.safetensors"), "pt").metadata()["config"])
        self.assertEqual(meta["bn_folded"], 12 + 5 + 5 * 3)
        self.assertEqual(meta["refiners"]["16"]["local_corr_radius"], 2)

    def test_wrapped_f16_and_prefix(self):
        tree = self.small(3)
        sd = tree.state_dict()
        torch.save(sd, self.path("flat.pth"))
        torch.save({"model": {"module." + k: v for k, v in sd.items()}, "epoch": 1}, self.path("wrapped.pth"))
        convert_roma.convert(self.path("flat.pth"), self.path("flat.safetensors"), quiet=True)
        convert_roma.convert(self.path("wrapped.pth"), self.path("w16.safetensors"), f16=True, quiet=True)
        a, b = load_file(self.path("flat.safetensors")), load_file(self.path("w16.safetensors"))
        self.assertEqual(sorted(a), sorted(b))
        for k in a:
            self.assertEqual(b[k].dtype, torch.float16)
            folded64, _ = convert_roma.fold(sd)
            break
        for k in a:
            self.assertTrue(torch.equal(b[k], folded64[k].to(torch.float16)), k)
            self.assertTrue(torch.equal(a[k], folded64[k].to(torch.float32)), k)

    def test_errors_name_the_tensor(self):
        sd = self.small(4).state_dict()
        cases = [
            ("missing_bn", {k: v for k, v in sd.items() if k != "decoder.conv_refiner.8.hidden_blocks.1.1.running_var"},
             r"missing tensor 'decoder\.conv_refiner\.8\.hidden_blocks\.1\.1\.running_var'"),
            ("bn_shape", dict(sd, **{"encoder.cnn.layers.4.weight": torch.ones(5)}),
             r"tensor 'encoder\.cnn\.layers\.4\.weight': expected shape \[4\], found \[5\]"),
            ("extra", dict(sd, **{"decoder.something": torch.ones(1)}), r"unexpected tensor 'decoder\.something'"),
            ("proj_in", dict(sd, **{"decoder.proj.4.0.weight": torch.ones(6, 7, 1, 1)}),
             r"'decoder\.proj\.4\.0\.weight': 7 input channels, but the VGG stride-4 features have 16"),
            ("corr", dict(sd, **{"decoder.conv_refiner.16.disp_emb.weight": torch.ones(9, 2, 1, 1)}),
             r"not a \(2r\+1\)\^2 correlation window"),
            ("no_conv", {k: v for k, v in sd.items() if not k.startswith("encoder.cnn.layers.17.")},
             r"missing tensor 'encoder\.cnn\.layers\.17\.weight'"),
        ]
        for name, bad, pattern in cases:
            with self.subTest(name):
                torch.save(bad, self.path(name + ".pth"))
                with self.assertRaisesRegex(convert_roma.ConvertError, pattern):
                    convert_roma.convert(self.path(name + ".pth"), self.path(name + ".safetensors"), quiet=True)
                self.assertFalse(os.path.exists(self.path(name + ".safetensors")))

    def test_cli(self):
        torch.save(self.small(5).state_dict(), self.path("c.pth"))
        script = os.path.join(HERE, "convert_roma.py")
        r = subprocess.run([sys.executable, script, self.path("c.pth"), self.path("c.safetensors"), "--f16"],
                           capture_output=True, text=True)
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertIn("32 BatchNorms folded", r.stdout)
        torch.save({"optimizer": {}}, self.path("bad.pth"))
        r = subprocess.run([sys.executable, script, self.path("bad.pth"), self.path("bad.safetensors")],
                           capture_output=True, text=True)
        self.assertEqual(r.returncode, 1)
        self.assertIn("not a state_dict", r.stderr)


if __name__ == "__main__":
    unittest.main(verbosity=2)
