#!/usr/bin/env python3
"""Tests of peer_cfog.py. Run: python3 weights-tools/test_peer_cfog.py (about 20 s; numpy + OpenCV).

The expected priors, hashes and generator outputs were printed by scc-loc's own code
(`evaluation_prior` + the clamp of `sccloc eval`, `fnv1a`, `Rng`) on the shipped demo scene."""

import json
import math
import os
import subprocess
import sys
import tempfile
import unittest

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import numpy as np  # noqa: E402

import peer_cfog as pc  # noqa: E402

DEMO = os.path.join(HERE, "..", "demo", "scene")
NAME1 = "./Data/Thermal-UAV/test/demo/p1/Thermal/SIM_0001.JPG"
# scc-loc on demo/scene: name -> (clamped prior E, N, unclamped prior E, N, truth E, N)
RUST_PRIORS = {
    "SIM_0001.JPG": (694922.081667, 3130699.750000, 694922.081666782, 3130706.016944932, 694951.320411, 3130600.827905),
    "SIM_0002.JPG": (694950.772923, 3130450.250000, 694950.772922524, 3130425.368251064, 694972.787357, 3130531.348174),
    "SIM_0003.JPG": (695035.944576, 3130496.485593, 695035.944576122, 3130496.485593280, 694974.049049, 3130546.459239),
    "SIM_0004.JPG": (694951.328300, 3130699.750000, 694951.328300013, 3130749.813103965, 694982.886224, 3130647.204737),
    "SIM_0005.JPG": (694901.269611, 3130599.373025, 694901.269611288, 3130599.373024713, 694878.473414, 3130589.005465),
    "SIM_0006.JPG": (694866.243331, 3130450.250000, 694866.243330695, 3130394.525877962, 694897.990735, 3130509.419175),
}


def cfog_reference(img, bins=9, sigma=2.0, eps=0.05):
    """A direct port of src/cpu/structural.rs (gradient_bins, gaussian blur, orient_norm)."""
    h, w = img.shape
    p = np.pad(img.astype(np.float64), 1, mode="edge")
    gx = ((p[:-2, 2:] + 2 * p[1:-1, 2:] + p[2:, 2:]) - (p[:-2, :-2] + 2 * p[1:-1, :-2] + p[2:, :-2])) * 0.125
    gy = ((p[2:, :-2] + 2 * p[2:, 1:-1] + p[2:, 2:]) - (p[:-2, :-2] + 2 * p[:-2, 1:-1] + p[:-2, 2:])) * 0.125
    m = np.hypot(gx, gy)
    th = np.arctan2(gy, gx)
    th[th < 0] += np.pi
    th[th >= np.pi] -= np.pi
    t = th * bins / np.pi - 0.5
    tf = np.floor(t)
    fr = t - tf
    k0 = (tf.astype(int) + bins) % bins
    k1 = (k0 + 1) % bins
    out = np.zeros((bins, h, w))
    for k in range(bins):
        out[k] += np.where(k0 == k, m * (1 - fr), 0) + np.where(k1 == k, m * fr, 0)
    r = max(int(math.ceil(3 * sigma)), 1)
    wts = np.exp(-0.5 * np.arange(-r, r + 1) ** 2 / sigma ** 2)
    wts /= wts.sum()

    def blur1(a, ax):
        pad = [(0, 0)] * 3
        pad[ax] = (r, r)
        ap = np.pad(a, pad, mode="edge")
        o = np.zeros_like(a)
        for i, wt in enumerate(wts):
            sl = [slice(None)] * 3
            sl[ax] = slice(i, i + a.shape[ax])
            o += wt * ap[tuple(sl)]
        return o

    out = blur1(blur1(out, 2), 1)
    sm = 0.5 * out + 0.25 * np.roll(out, 1, 0) + 0.25 * np.roll(out, -1, 0)
    return (sm / np.sqrt((sm ** 2).sum(0) + eps * eps)).transpose(1, 2, 0)


class PeerCfogTest(unittest.TestCase):
    def test_generator_and_hash_are_scc_locs(self):
        self.assertEqual(pc.fnv1a(pc.FNV1A_BASIS, NAME1.encode()), 0x43B98BAC782DE1D3)
        self.assertEqual(pc.Rng(1).next_u64(), 0xB3F2AF6D0FC710C5)
        self.assertAlmostEqual(pc.Rng(pc.DEFAULT_PRIOR_SEED ^ 0x43B98BAC782DE1D3).next_f64(), 0.37817189982888033, places=15)

    def test_priors_equal_scc_locs_on_the_demo_scene(self):
        reg = pc.Region(DEMO, "demo")
        for name, (ce, cn, ue, un, te, tn) in RUST_PRIORS.items():
            full = f"./Data/Thermal-UAV/test/demo/p1/Thermal/{name}"
            e, n = pc.evaluation_prior(full, te, tn, pc.PRIOR_OFFSET_M, pc.DEFAULT_PRIOR_SEED)
            self.assertAlmostEqual(e, ue, delta=1e-6)
            self.assertAlmostEqual(n, un, delta=1e-6)
        out = subprocess.run([sys.executable, os.path.join(HERE, "peer_cfog.py"), "--root", DEMO, "--region", "demo", "--print-priors"],
                             capture_output=True, text=True, check=True).stdout.split("\n")
        got = {ln.split()[0].rsplit("/", 1)[1]: (float(ln.split()[1]), float(ln.split()[2])) for ln in out if ln.strip()}
        self.assertEqual(set(got), set(RUST_PRIORS))
        for name, v in RUST_PRIORS.items():
            self.assertAlmostEqual(got[name][0], v[0], delta=2e-6)
            self.assertAlmostEqual(got[name][1], v[1], delta=2e-6)
        self.assertEqual(str(reg.zone), "49N")

    def test_utm_round_trip_and_truth(self):
        z = pc.UtmZone.parse("49N")
        e, n = pc.wgs84_to_utm(28.287020669279958, 112.98784506924767, z)
        self.assertAlmostEqual(e, 694951.320411, delta=1e-6)
        self.assertAlmostEqual(n, 3130600.827905, delta=1e-6)
        lat, lon = pc.utm_to_wgs84(e, n, z)
        self.assertAlmostEqual(lat, 28.287020669279958, places=10)
        self.assertAlmostEqual(lon, 112.98784506924767, places=10)

    def test_cfog_matches_the_rust_cpu_reference(self):
        rng = np.random.default_rng(3)
        img = rng.random((37, 53)).astype(np.float32)
        d = pc.cfog(img)
        self.assertEqual(d.shape, (37, 53, 9))
        self.assertLess(float(np.abs(d - cfog_reference(img)).max()), 5e-4)

    def test_masked_ncc_matches_brute_force(self):
        rng = np.random.default_rng(4)
        a = rng.random((20, 24, 3)).astype(np.float32)
        va = (rng.random((20, 24)) > 0.2).astype(np.float32)
        t = rng.random((5, 7, 3)).astype(np.float32)
        mt = (rng.random((5, 7)) > 0.3).astype(np.float32)
        s = pc.masked_ncc(a, va, t, mt, 5.0)
        for y in range(0, s.shape[0], 3):
            for x in range(0, s.shape[1], 4):
                w = mt * va[y: y + 5, x: x + 7]
                n = w.sum()
                if n < 5:
                    self.assertEqual(s[y, x], -1.0)
                    continue
                aw, tw = a[y: y + 5, x: x + 7], t
                ma = (aw * w[..., None]).sum((0, 1)) / n
                mtt = (tw * w[..., None]).sum((0, 1)) / n
                cov = ((aw - ma) * (tw - mtt) * w[..., None]).sum()
                vaa = (((aw - ma) ** 2) * w[..., None]).sum()
                vtt = (((tw - mtt) ** 2) * w[..., None]).sum()
                self.assertAlmostEqual(float(s[y, x]), cov / math.sqrt(vaa * vtt), places=4)

    def test_demo_scene_end_to_end(self):
        with tempfile.TemporaryDirectory() as d:
            r = subprocess.run([sys.executable, os.path.join(HERE, "peer_cfog.py"), "--root", DEMO, "--region", "demo", "--limit", "2", "--out", d, "-q"],
                               capture_output=True, text=True)
            self.assertEqual(r.returncode, 0, r.stderr)
            with open(os.path.join(d, "summary.json")) as f:
                s = json.load(f)
            # the keys of sccloc eval's summary.json (src/eval/metrics.rs)
            self.assertEqual(set(s), {"n_queries", "failures", "recall_at", "acc_at_5", "acc_at_10", "acc_at_20", "mean_error_m", "sd_error_m",
                                      "median_error_m", "time_per_query_s", "stage_time_s", "peak_device_bytes", "adapter"})
            self.assertEqual(set(s["recall_at"]), {"1", "3", "5", "10"})
            self.assertEqual(s["n_queries"], 2)
            self.assertEqual(s["recall_at"]["5"], 100.0)
            self.assertEqual(s["acc_at_5"], 100.0)  # both demo queries: 2-4 m with the default settings
            with open(os.path.join(d, "results.csv")) as f:
                header = f.readline().strip().split(",")
            self.assertEqual(header[:19], ["name", "pred_e", "pred_n", "pred_lat", "pred_lon", "pred_alt", "true_e", "true_n", "true_lat", "true_lon",
                                           "true_alt", "error_m", "retrieval_hit_at_5", "best_pde", "selected_rank", "reliability", "yaw_deg",
                                           "pitch_deg", "time_s"])
            self.assertEqual(header[-1], "error")


if __name__ == "__main__":
    unittest.main(verbosity=2)
