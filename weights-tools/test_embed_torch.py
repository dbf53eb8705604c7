#!/usr/bin/env python3
"""Tests of embed_torch.py / compare_embed.py. Run: python3 weights-tools/test_embed_torch.py"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import unittest

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from safetensors.torch import load_file, save_file  # noqa: E402

import embed_torch  # noqa: E402

FIXTURE = os.path.join(HERE, "..", "tests", "fixtures", "dinov2_b_reg4_rect.safetensors")


class EmbedTorchTest(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()

    def tearDown(self):
        self.tmp.cleanup()

    def path(self, n):
        return os.path.join(self.tmp.name, n)

    def test_model_from_weights_reproduces_fixture(self):
        t = load_file(FIXTURE)
        weights = {k: v for k, v in t.items() if not k.startswith("out.") and k != "input"}
        save_file(weights, self.path("w.safetensors"))
        model, cfg = embed_torch.load_model(self.path("w.safetensors"), num_heads=2)
        self.assertEqual(cfg["num_register_tokens"], 4)
        with torch.inference_mode():
            out = model.forward_features(t["input"])
        # same official code and weights: equal up to thread-count-dependent summation order
        for k in ("x_norm_patchtokens", "x_norm_clstoken"):
            want = t["out." + k]
            self.assertLess(((out[k] - want).abs().max() / want.abs().max()).item(), 1e-6, k)

    def test_read_grey_and_16_bit(self):
        g8 = np.arange(28 * 42, dtype=np.uint32).reshape(28, 42) % 256
        cv2.imwrite(self.path("g8.png"), g8.astype(np.uint8))
        cv2.imwrite(self.path("g16.png"), (g8 * 257).astype(np.uint16))
        bgr = np.stack([g8, 255 - g8, g8 // 2], axis=2).astype(np.uint8)
        cv2.imwrite(self.path("c.png"), bgr)
        a, b = embed_torch.read_rgb01(self.path("g8.png")), embed_torch.read_rgb01(self.path("g16.png"))
        self.assertEqual(a.shape, (28, 42, 3))
        self.assertTrue(np.allclose(a, b, atol=1e-7))
        self.assertTrue(np.array_equal(a[:, :, 0], a[:, :, 2]))
        c = embed_torch.read_rgb01(self.path("c.png"))
        self.assertTrue(np.allclose(c[:, :, 0] * 255, g8 // 2))  # red = BGR's third plane
        self.assertTrue(np.allclose(c[:, :, 2] * 255, g8))

    def test_cli_and_compare(self):
        t = load_file(FIXTURE)
        save_file({k: v for k, v in t.items() if not k.startswith("out.") and k != "input"}, self.path("w.safetensors"))
        img = (np.random.default_rng(1).random((50, 90, 3)) * 255).astype(np.uint8)
        cv2.imwrite(self.path("i.png"), img)
        run = [sys.executable, os.path.join(HERE, "embed_torch.py"), "--weights", self.path("w.safetensors"),
               "--num-heads", "2", "--image", self.path("i.png"), "--size", "42x70"]
        r1 = subprocess.run(run + ["--out", self.path("a.safetensors")], capture_output=True, text=True)
        self.assertEqual(r1.returncode, 0, r1.stderr)
        r2 = subprocess.run(run + ["--resize", "bilinear", "--out", self.path("b.safetensors")], capture_output=True, text=True)
        self.assertEqual(r2.returncode, 0, r2.stderr)
        a = load_file(self.path("a.safetensors"))
        self.assertEqual(list(a["patch_tokens"].shape), [15, 32])
        self.assertAlmostEqual(a["gem"].norm().item(), 1.0, places=5)
        cmp = os.path.join(HERE, "compare_embed.py")
        same = subprocess.run([sys.executable, cmp, self.path("a.safetensors"), self.path("a.safetensors")])
        self.assertEqual(same.returncode, 0)
        diff = subprocess.run([sys.executable, cmp, self.path("a.safetensors"), self.path("b.safetensors")],
                              capture_output=True, text=True)
        self.assertEqual(diff.returncode, 1)  # bicubic vs bilinear resize: different inputs
        self.assertIn("> rtol", diff.stdout)


if __name__ == "__main__":
    unittest.main(verbosity=2)
