#!/usr/bin/env python3
"""An honest OpenCV peer of `sccloc eval` with the weight-free (structural, CFOG) backend.

What a competent user would write with numpy + OpenCV instead of scc-loc, under the same
protocol, so that scc-loc's speed work can be benchmarked side by side:

* the same dataset layout (ROOT/Regions_params/REGION.yaml, ROOT/Data/metadata/SPLIT_Thermal.json),
  the same evaluation prior (truth + U(-120, 120) m per axis, seeded by a hash of the query name:
  scc-loc's SplitMix64/xoshiro256** and FNV-1a ported bit for bit, so both get the same priors),
  the same optional telemetry noise (--noise-yaw/--noise-pitch/--noise-height-percent, same draws),
  the same 600 m search area clamped to the map and rotated by the yaw prior;
* retrieval: the query resampled onto the ground plane by its pitch and height priors, CFOG
  descriptors (Sobel, 9 orientation bins over 0-180 deg, Gaussian sigma 2 px, [1,2,1]/4 across
  orientations, per-pixel L2) pooled on an 8-px grid, heading offsets -10..10 deg in 5 deg steps at
  the prior's scale (`--set scales=[0.9,1.0,1.1]` for sccloc's earlier grid), masked zero-mean
  NCC over the whole rotated search area by FFT correlation (cv2.matchTemplate TM_CCORR on the descriptor channels, summed), NMS, Top-5, sub-cell peaks;
* matching per candidate, at map resolution: the query warped into the map by the candidate's
  hypothesis, a global residual search (-2.5/0/+2.5 deg x 0.95/1/1.05, and back to the telemetry's
  heading and scale; translation by one masked FFT correlation of the whole footprint), then
  guided template matches on a grid (ZNCC of the CFOG channels, sub-pixel peaks, two passes),
  cv2.findHomography(USAC_MAGSAC) as the outlier filter;
* pose: the map points lifted on the DSM (bilinear), cv2.solvePnPRansac (USAC_MAGSAC, 8 px, 1000
  iterations, 0.999), then the paper's constrained refinement (Levenberg-Marquardt on the
  reprojection error + lambda_roll = 1000 on the roll + lambda_pitch = 15/deg on the telemetry
  pitch), as scc-loc's;
* selection: the candidate with the most PnP inliers (ties: lower reprojection error); scc-loc
  runs CD-RAPS instead.

It writes OUT/summary.json with the keys of `sccloc eval`'s summary.json, OUT/results.csv with its
columns and OUT/results.jsonl, and prints a one-line summary. Per-query time excludes loading the
map, the DSM and the image (all read once, up front), as scc-loc's time_per_query_s does.

    pip install numpy opencv-python-headless
    python3 weights-tools/peer_cfog.py --root demo/scene --region demo --out out/peer_demo
"""
import argparse
import csv
import json
import math
import os
import struct
import sys
import time

os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
import cv2  # noqa: E402
import numpy as np  # noqa: E402

# ----------------------------------------------------------------------------------------------
# Protocol constants (scc-loc's defaults)
# ----------------------------------------------------------------------------------------------
PRIOR_OFFSET_M = 120.0
DEFAULT_PRIOR_SEED = 0x5CC10C
DEFAULT_NOISE_SEED = 7
HEIGHT_NOISE_STREAM = 0x9E3779B97F4A7C15
SEARCH_SIDE_M = 600.0
TILE_S_GSD = 1.5
TILE_MIN_BLOCK = 10
TOP_N = 5
HEADING_OFFSETS_DEG = [-10.0, -5.0, 0.0, 5.0, 10.0]
SCALES = [1.0]  # sccloc's retrieval.structural.scales (it searched 0.9/1.0/1.1 before)
FAILURE_ERROR_M = 1000.0
PDE_HIT = 0.5
RECALL_NS = [1, 3, 5, 10]
LUMA = (0.299, 0.587, 0.114)
RECTIFY_MAX_EXTENT = 2.0
PNP_THRESHOLD_PX = 8.0
PNP_ITERATIONS = 1000
PNP_CONFIDENCE = 0.999
MIN_INLIERS = 5

M64 = (1 << 64) - 1
FNV1A_BASIS = 0xCBF29CE484222325
# scc-loc's constant as written in src/util/rng.rs (0x1000_0000_01b3 = 2^44 + 0x1b3), which is not
# the standard FNV-1a 64-bit prime 0x100000001b3 (2^40 + 0x1b3); reproduced as is, so the priors
# and noise draws match sccloc eval's.
FNV1A_PRIME = 0x1000000001B3


# ----------------------------------------------------------------------------------------------
# scc-loc's deterministic RNG (src/util/rng.rs), bit for bit
# ----------------------------------------------------------------------------------------------
def fnv1a(start, data):
    h = start & M64
    for b in data:
        h = ((h ^ b) * FNV1A_PRIME) & M64
    return h


def _rotl(x, k):
    return ((x << k) | (x >> (64 - k))) & M64


class Rng:
    """SplitMix64-seeded xoshiro256** (src/util/rng.rs)."""

    def __init__(self, seed):
        x = seed & M64
        s = []
        for _ in range(4):
            x = (x + 0x9E3779B97F4A7C15) & M64
            z = x
            z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & M64
            z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & M64
            s.append(z ^ (z >> 31))
        self.s = s

    def next_u64(self):
        s = self.s
        r = (_rotl((s[1] * 5) & M64, 7) * 9) & M64
        t = (s[1] << 17) & M64
        s[2] ^= s[0]
        s[3] ^= s[1]
        s[1] ^= s[2]
        s[0] ^= s[3]
        s[2] ^= t
        s[3] = _rotl(s[3], 45)
        return r

    def next_f64(self):
        return (self.next_u64() >> 11) * (1.0 / (1 << 53))

    def uniform(self, lo, hi):
        return lo + (hi - lo) * self.next_f64()


def evaluation_prior(name, te, tn, max_offset_m, seed):
    """src/geo/prior.rs: truth + U(-o, o) per axis from seed ^ FNV-1a(name)."""
    r = Rng((seed ^ fnv1a(FNV1A_BASIS, name.encode())) & M64)
    de = r.uniform(-max_offset_m, max_offset_m)
    dn = r.uniform(-max_offset_m, max_offset_m)
    return te + de, tn + dn


def noise_rng(name, seed):
    """src/eval/run.rs `seeded`: the seed enters the FNV state."""
    return Rng(fnv1a((seed ^ FNV1A_BASIS) & M64, name.encode()))


# ----------------------------------------------------------------------------------------------
# UTM <-> WGS84 (src/geo/utm.rs: Krueger series to sixth order)
# ----------------------------------------------------------------------------------------------
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
UTM_K0 = 0.9996


def _series():
    f = WGS84_F
    n = f / (2.0 - f)
    n2, n3, n4, n5, n6 = n * n, n ** 3, n ** 4, n ** 5, n ** 6
    e = math.sqrt(f * (2.0 - f))
    a_rect = WGS84_A / (1.0 + n) * (1.0 + n2 / 4.0 + n4 / 64.0 + n6 / 256.0)
    alpha = [
        n / 2.0 - 2.0 / 3.0 * n2 + 5.0 / 16.0 * n3 + 41.0 / 180.0 * n4 - 127.0 / 288.0 * n5 + 7891.0 / 37800.0 * n6,
        13.0 / 48.0 * n2 - 3.0 / 5.0 * n3 + 557.0 / 1440.0 * n4 + 281.0 / 630.0 * n5 - 1983433.0 / 1935360.0 * n6,
        61.0 / 240.0 * n3 - 103.0 / 140.0 * n4 + 15061.0 / 26880.0 * n5 + 167603.0 / 181440.0 * n6,
        49561.0 / 161280.0 * n4 - 179.0 / 168.0 * n5 + 6601661.0 / 7257600.0 * n6,
        34729.0 / 80640.0 * n5 - 3418889.0 / 1995840.0 * n6,
        212378941.0 / 319334400.0 * n6,
    ]
    beta = [
        n / 2.0 - 2.0 / 3.0 * n2 + 37.0 / 96.0 * n3 - 1.0 / 360.0 * n4 - 81.0 / 512.0 * n5 + 96199.0 / 604800.0 * n6,
        1.0 / 48.0 * n2 + 1.0 / 15.0 * n3 - 437.0 / 1440.0 * n4 + 46.0 / 105.0 * n5 - 1118711.0 / 3870720.0 * n6,
        17.0 / 480.0 * n3 - 37.0 / 840.0 * n4 - 209.0 / 4480.0 * n5 + 5569.0 / 90720.0 * n6,
        4397.0 / 161280.0 * n4 - 11.0 / 504.0 * n5 - 830251.0 / 7257600.0 * n6,
        4583.0 / 161280.0 * n5 - 108847.0 / 3991680.0 * n6,
        20648693.0 / 638668800.0 * n6,
    ]
    return e, a_rect, alpha, beta


_E, _A_RECT, _ALPHA, _BETA = _series()


class UtmZone:
    def __init__(self, zone, north):
        if not 1 <= zone <= 60:
            raise ValueError(f"UTM zone {zone} outside 1..60")
        self.zone, self.north = zone, north

    @staticmethod
    def parse(s):
        t = "".join(str(s).split())
        digits = ""
        for c in t:
            if c.isdigit():
                digits += c
            else:
                break
        rest = t[len(digits):].upper()
        if not digits:
            raise ValueError(f"UTM_SYSTEM {s!r}: expected a zone like 49N")
        if rest in ("", "N", "NORTH"):
            north = True
        elif rest in ("S", "SOUTH"):
            north = False
        elif len(rest) == 1 and "N" <= rest <= "X" and rest != "O":
            north = True
        elif len(rest) == 1 and "C" <= rest <= "M" and rest != "I":
            north = False
        else:
            raise ValueError(f"UTM_SYSTEM {s!r}: expected a zone like 49N")
        return UtmZone(int(digits), north)

    def cm(self):
        return self.zone * 6.0 - 183.0

    def fn(self):
        return 0.0 if self.north else 10_000_000.0

    def __str__(self):
        return f"{self.zone}{'N' if self.north else 'S'}"


def wgs84_to_utm(lat, lon, z):
    phi = math.radians(lat)
    lam = math.radians(((lon - z.cm() + 180.0) % 360.0) - 180.0)
    tau = math.tan(phi)
    sigma = math.sinh(_E * math.atanh(_E * tau / math.sqrt(1.0 + tau * tau)))
    tau_p = tau * math.sqrt(1.0 + sigma * sigma) - sigma * math.sqrt(1.0 + tau * tau)
    xi_p = math.atan2(tau_p, math.cos(lam))
    eta_p = math.asinh(math.sin(lam) / math.sqrt(tau_p * tau_p + math.cos(lam) ** 2))
    xi, eta = xi_p, eta_p
    for j, a in enumerate(_ALPHA):
        k = 2.0 * (j + 1.0)
        xi += a * math.sin(k * xi_p) * math.cosh(k * eta_p)
        eta += a * math.cos(k * xi_p) * math.sinh(k * eta_p)
    return 500_000.0 + UTM_K0 * _A_RECT * eta, z.fn() + UTM_K0 * _A_RECT * xi


def utm_to_wgs84(e, n, z):
    xi = (n - z.fn()) / (UTM_K0 * _A_RECT)
    eta = (e - 500_000.0) / (UTM_K0 * _A_RECT)
    xi_p, eta_p = xi, eta
    for j, b in enumerate(_BETA):
        k = 2.0 * (j + 1.0)
        xi_p -= b * math.sin(k * xi) * math.cosh(k * eta)
        eta_p -= b * math.cos(k * xi) * math.sinh(k * eta)
    sh, sx, cx = math.sinh(eta_p), math.sin(xi_p), math.cos(xi_p)
    tau_p = sx / math.sqrt(sh * sh + cx * cx)
    lam = math.atan2(sh, cx)
    e2 = _E * _E
    tau = tau_p
    for _ in range(8):
        sigma = math.sinh(_E * math.atanh(_E * tau / math.sqrt(1.0 + tau * tau)))
        tau_i = tau * math.sqrt(1.0 + sigma * sigma) - sigma * math.sqrt(1.0 + tau * tau)
        d = (tau_p - tau_i) / math.sqrt(1.0 + tau_i * tau_i) * (1.0 + (1.0 - e2) * tau * tau) / ((1.0 - e2) * math.sqrt(1.0 + tau * tau))
        tau += d
        if abs(d) < 1e-14:
            break
    lat = math.degrees(math.atan(tau))
    lon = ((math.degrees(lam) + z.cm() + 180.0) % 360.0) - 180.0
    return lat, lon


# ----------------------------------------------------------------------------------------------
# Dataset layout (src/geo/region.rs, src/geo/query.rs)
# ----------------------------------------------------------------------------------------------
def load_yaml(path):
    """PyYAML when installed; otherwise the flat `key: value` / `- item` / `[a, b]` subset the
    region files use."""
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    try:
        import yaml  # type: ignore

        return yaml.safe_load(text)
    except ImportError:
        pass

    def scalar(v):
        v = v.strip()
        if (v.startswith('"') and v.endswith('"')) or (v.startswith("'") and v.endswith("'")):
            return v[1:-1]
        if v.startswith("[") and v.endswith("]"):
            return [scalar(x) for x in v[1:-1].split(",") if x.strip()]
        if v in ("", "~", "null"):
            return None
        try:
            return int(v)
        except ValueError:
            pass
        try:
            return float(v)
        except ValueError:
            return v

    out, key = {}, None
    for raw in text.splitlines():
        line = raw.split(" #")[0].rstrip()
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        if line.lstrip().startswith("- ") and key is not None:
            if not isinstance(out.get(key), list):
                out[key] = []
            out[key].append(scalar(line.lstrip()[2:]))
            continue
        k, _, v = line.partition(":")
        key = k.strip()
        out[key] = scalar(v) if v.strip() else None
    return out


def resolve_path(root, p):
    p = str(p).strip()
    if os.path.isabs(p):
        return p
    while p.startswith("./"):
        p = p[2:]
    return os.path.join(root, p)


def geotiff_transform(path):
    """(x0, y0, res) from ModelPixelScale (33550) + ModelTiepoint (33922) of a classic TIFF, or
    None. The fallback where the region file lacks the georeference."""
    with open(path, "rb") as f:
        data = f.read(1 << 20)
    if data[:2] not in (b"II", b"MM"):
        return None
    en = "<" if data[:2] == b"II" else ">"
    if struct.unpack(en + "H", data[2:4])[0] != 42:
        return None
    off = struct.unpack(en + "I", data[4:8])[0]
    n = struct.unpack(en + "H", data[off:off + 2])[0]
    tags = {}
    for i in range(n):
        e = data[off + 2 + 12 * i: off + 14 + 12 * i]
        tag, typ, cnt, val = struct.unpack(en + "HHII", e)
        if typ == 12 and tag in (33550, 33922):
            with open(path, "rb") as f:
                f.seek(val)
                tags[tag] = struct.unpack(en + "%dd" % cnt, f.read(8 * cnt))
    if 33550 in tags and 33922 in tags:
        sx = tags[33550][0]
        tp = tags[33922]
        return (tp[3] - tp[0] * sx, tp[4] + tp[1] * sx, sx)
    return None


class Region:
    def __init__(self, root, name, ref_type="HIGH"):
        path = os.path.join(root, "Regions_params", f"{name}.yaml")
        doc = load_yaml(path)
        g = lambda k: doc.get(f"{name}_{k}")  # noqa: E731
        rt = lambda k: g(f"{ref_type}_{k}")  # noqa: E731
        self.name = name
        self.ref_path = resolve_path(root, rt("REF_PATH"))
        self.dsm_path = resolve_path(root, rt("DSM_PATH"))
        if g("UTM_SYSTEM") is None:
            raise SystemExit(f"{path}: {name}_UTM_SYSTEM missing (this peer does not read GeoKeys)")
        self.zone = UtmZone.parse(g("UTM_SYSTEM"))
        x0, y0, res = rt("REF_initialX"), rt("REF_initialY"), rt("REF_resolution")
        if x0 is None or y0 is None or res is None:
            t = geotiff_transform(self.ref_path)
            if t is None:
                raise SystemExit(f"{path}: no ortho georeference in the file nor in {self.ref_path}")
            x0, y0, res = t
        self.ref_t = (float(x0), float(y0), float(res))
        dres, rc, dc = rt("DSM_resolution"), rt("REF_COORDINATE"), rt("DSM_COORDINATE")
        if dres is not None and rc is not None and dc is not None:
            x0, y0, r = self.ref_t
            dres = float(dres)
            self.dsm_t = (x0 + float(rc[0]) * r - float(dc[0]) * dres, y0 - float(rc[1]) * r + float(dc[1]) * dres, dres)
        else:
            t = geotiff_transform(self.dsm_path)
            if t is None:
                raise SystemExit(f"{path}: no DSM georeference in the file nor in {self.dsm_path}")
            self.dsm_t = t
        # Map and DSM, read whole once (outside the per-query time, as scc-loc's is).
        img = cv2.imread(self.ref_path, cv2.IMREAD_UNCHANGED)
        if img is None:
            raise SystemExit(f"cannot read {self.ref_path}")
        self.ref_grey = to_grey(img)
        dsm = cv2.imread(self.dsm_path, cv2.IMREAD_UNCHANGED)
        if dsm is None:
            raise SystemExit(f"cannot read {self.dsm_path}")
        if dsm.ndim == 3:
            dsm = dsm[..., 0]
        dsm = dsm.astype(np.float32)
        dsm[~np.isfinite(dsm) | (dsm < -1e4) | (dsm > 1e5)] = np.nan
        self.dsm = dsm
        self.ref_size = (self.ref_grey.shape[1], self.ref_grey.shape[0])

    def pixel_to_utm(self, x, y):
        x0, y0, r = self.ref_t
        return x0 + x * r, y0 - y * r

    def utm_to_pixel(self, e, n):
        x0, y0, r = self.ref_t
        return (e - x0) / r, (y0 - n) / r

    def world_at(self, mx, my):
        """World points (E, N, h) at continuous map pixels (arrays), bilinear between DSM cell
        centres; NaN where off the DSM or no-data."""
        e, n = self.pixel_to_utm(mx, my)
        x0, y0, r = self.dsm_t
        u = (e - x0) / r - 0.5
        v = (y0 - n) / r - 0.5
        h, w = self.dsm.shape
        ok = (u >= 0) & (v >= 0) & (u < w - 1) & (v < h - 1)
        c0 = np.clip(np.floor(u).astype(np.int64), 0, w - 2)
        r0 = np.clip(np.floor(v).astype(np.int64), 0, h - 2)
        fu, fv = u - c0, v - r0
        d = self.dsm
        z = (1 - fv) * ((1 - fu) * d[r0, c0] + fu * d[r0, c0 + 1]) + fv * ((1 - fu) * d[r0 + 1, c0] + fu * d[r0 + 1, c0 + 1])
        z = np.where(ok, z, np.nan)
        return np.stack([e, n, z], axis=1)


def to_grey(img):
    """BT.601 luma in [0, 1] of an 8/16-bit or float image (cv2 channel order BGR[A])."""
    if img.dtype == np.uint8:
        f = img.astype(np.float32) / 255.0
    elif img.dtype == np.uint16:
        f = img.astype(np.float32) / 65535.0
    else:
        f = img.astype(np.float32)
    if f.ndim == 2:
        return f
    if f.shape[2] == 1:
        return f[..., 0]
    if f.shape[2] == 2:
        return f[..., 0]
    b, g, r = f[..., 0], f[..., 1], f[..., 2]
    return (LUMA[0] * r + LUMA[1] * g + LUMA[2] * b).astype(np.float32)


FIELDS = ["lat", "lon", "abs_height", "rel_height", "pitch", "yaw", "cam_size", "focal_len", "width", "height"]


def load_queries(root, split, region):
    path = os.path.join(root, "Data", "metadata", f"{split}_Thermal.json")
    with open(path, encoding="utf-8") as fh:
        items = json.load(fh)
    marker = f"/{split}/{region}/"
    out = []
    for i, it in enumerate(items):
        name = str(it.get("name", "")).strip() or f"#{i}"
        if f"Data/Thermal-UAV/{split}/" in name and marker not in name.replace("\\", "/"):
            continue
        q = {"name": name}
        err = None
        for f in FIELDS:
            try:
                q[f] = float(it[f])
                if not math.isfinite(q[f]):
                    raise ValueError
            except (KeyError, TypeError, ValueError):
                err = f"query {name}: field {f} missing or not a finite number"
                break
        q["roll"] = float(it.get("roll", 0.0) or 0.0)
        if err is None and not (-90.0 <= q["pitch"] < 0.0 and q["rel_height"] > 0):
            err = f"query {name}: impossible telemetry (pitch {q['pitch']}, rel_height {q['rel_height']})"
        if err is None:
            direct = resolve_path(root, name)
            img = direct if os.path.isfile(direct) else None
            if img is None:
                rd = os.path.join(root, "Data", "Thermal-UAV", split, region)
                base = os.path.basename(name)
                if os.path.isdir(rd):
                    for p in sorted(os.listdir(rd)):
                        c = os.path.join(rd, p, "Thermal", base)
                        if os.path.isfile(c):
                            img = c
                            break
            if img is None:
                err = f"query {name}: image not found"
            q["image_path"] = img
        q["error"] = err
        out.append(q)
    return out


# ----------------------------------------------------------------------------------------------
# Camera (src/geo/camera.rs)
# ----------------------------------------------------------------------------------------------
def intrinsics(cam_size, focal, w, h):
    pix = cam_size / math.hypot(w, h)
    f = focal / pix
    return np.array([[f, 0, w / 2.0], [0, f, h / 2.0], [0, 0, 1.0]])


def gsd_of(K, rel_height, pitch):
    return rel_height / (K[0, 0] * math.sin(math.radians(-pitch)))


def view_centre_flat(e, n, rel_height, yaw, pitch):
    d = rel_height / math.tan(math.radians(-pitch))
    return e + d * math.sin(math.radians(yaw)), n + d * math.cos(math.radians(yaw))


def ground_rectification(K, w, h, pitch, rel_height, gsd):
    """Output -> query homography (continuous pixels) of the bird's-eye view: output pixels are
    `gsd` metres, up = heading, centre = view centre (camera.rs `ground_rectification`)."""
    if not (-90.0 <= pitch < 0.0 and rel_height > 0 and gsd > 0):
        return None
    s, c = math.sin(math.radians(-pitch)), math.cos(math.radians(-pitch))
    hh = rel_height
    d = hh * c / s
    m = np.array([[1.0, 0, 0], [0, -s, -s * d + c * hh], [0, c, c * d + s * hh]])
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    cap_x, cap_y = RECTIFY_MAX_EXTENT * w / 2.0 * gsd, RECTIFY_MAX_EXTENT * h / 2.0 * gsd
    ex = ey = 0.0
    for px, py in [(0, 0), (w, 0), (0, h), (w, h)]:
        xn, yn = (px - cx) / fx, (py - cy) / fy
        dx, dy, dz = xn, -yn * s + c, -yn * c - s
        if dz >= -1e-9:
            ex, ey = cap_x, cap_y
            continue
        t = hh / -dz
        ex = max(ex, abs(t * dx))
        ey = max(ey, abs(t * dy - d))
    ex, ey = min(ex, cap_x), min(ey, cap_y)
    ow = max(int(round(2 * ex / gsd)), 8)
    oh = max(int(round(2 * ey / gsd)), 8)
    a = np.array([[gsd, 0, -gsd * ow / 2.0], [0, -gsd, gsd * oh / 2.0], [0, 0, 1.0]])
    hm = K @ m @ a
    q = hm @ np.array([ow / 2.0, oh / 2.0, 1.0])
    return hm / q[2], ow, oh


# ----------------------------------------------------------------------------------------------
# Geometry helpers: continuous-pixel maps as OpenCV index maps
# ----------------------------------------------------------------------------------------------
def _t(x, y):
    return np.array([[1.0, 0, x], [0, 1.0, y], [0, 0, 1.0]])


def cont_to_index(h):
    """A map between continuous pixel positions (centres at +0.5) as a map between OpenCV pixel
    indices (centres at integers)."""
    return _t(-0.5, -0.5) @ h @ _t(0.5, 0.5)


def warp_inv(src, h_dst_to_src, size, flags=cv2.INTER_LINEAR):
    """Resample `src` at dst -> src continuous homography; zero outside."""
    m = cont_to_index(h_dst_to_src)
    if abs(m[2, 0]) < 1e-15 and abs(m[2, 1]) < 1e-15:
        return cv2.warpAffine(src, (m[:2] / m[2, 2]).astype(np.float64), size, flags=flags | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return cv2.warpPerspective(src, m, size, flags=flags | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def apply_h(h, pts):
    p = np.asarray(pts, np.float64).reshape(-1, 2)
    q = np.c_[p, np.ones(len(p))] @ h.T
    return q[:, :2] / q[:, 2:3]


def rot_cw(deg):
    s, c = math.sin(math.radians(deg)), math.cos(math.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def standardise(img, valid=None):
    if valid is None:
        m, s = float(img.mean()), float(img.std())
        return ((img - m) / max(s, 1e-6)).astype(np.float32)
    v = valid > 0.5
    if v.sum() < 2:
        return np.zeros_like(img, np.float32)
    m, s = float(img[v].mean()), float(img[v].std())
    out = (img - m) / max(s, 1e-6)
    out[~v] = 0.0
    return out.astype(np.float32)


# ----------------------------------------------------------------------------------------------
# CFOG descriptor and masked NCC by FFT correlation
# ----------------------------------------------------------------------------------------------
def cfog(img, bins=9, sigma=2.0, eps=0.05):
    """CFOG channels [H, W, bins]: Sobel/8 (border replicated), orientation folded to 0-180 deg
    and split linearly between the two nearest bin centres (bin k centred at (k + 0.5)*180/bins),
    [1,2,1]/4 across orientations (circular), Gaussian sigma (border replicated), per-pixel L2
    v / sqrt(|v|^2 + eps^2): scc-loc's src/cpu/structural.rs.

    The linear split followed by the [1,2,1]/4 smoothing is one kernel of the circular distance d
    between the orientation and the bin centre, 0.25 * max(0, 2 - d) (in bins); it commutes with
    the spatial blur, so each channel is magnitude x kernel, then blurred."""
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE) * np.float32(0.125)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE) * np.float32(0.125)
    mag, ang = cv2.cartToPolar(gx, gy)  # ang in [0, 2pi)
    t = np.mod(ang, np.float32(np.pi)) * np.float32(bins / np.pi) - np.float32(0.5)
    mag = mag * np.float32(0.25)
    r = max(int(math.ceil(3 * sigma)), 1)
    planes = []
    nb = np.float32(bins)
    for k in range(bins):
        d = np.abs(t - np.float32(k))  # t in [-0.5, bins - 0.5): |t - k| < bins
        d = np.minimum(d, nb - d)  # circular distance
        w = mag * np.maximum(np.float32(2.0) - d, np.float32(0.0))
        planes.append(cv2.GaussianBlur(w, (2 * r + 1, 2 * r + 1), sigma, borderType=cv2.BORDER_REPLICATE))
    ss = planes[0] * planes[0]
    for pl in planes[1:]:
        ss += pl * pl
    inv = 1.0 / cv2.sqrt(ss + np.float32(eps * eps))
    return cv2.merge([pl * inv for pl in planes])


def pool(x, s):
    """Average pooling by s (floor; remainder dropped), any channel count."""
    h, w = x.shape[:2]
    ph, pw = h // s, w // s
    x = x[: ph * s, : pw * s]
    if x.ndim == 2:
        return x.reshape(ph, s, pw, s).mean(axis=(1, 3))
    return x.reshape(ph, s, pw, s, x.shape[2]).mean(axis=(1, 3))


def _corr(a, t):
    """Valid cross-correlation (sum over channels) by cv2.matchTemplate (FFT for large ones)."""
    return cv2.matchTemplate(np.ascontiguousarray(a, np.float32), np.ascontiguousarray(t, np.float32), cv2.TM_CCORR)


def masked_ncc(a, va, t, mt, min_weight):
    """Masked zero-mean NCC of template `t` [th, tw, C] (mask `mt`) at every valid placement over
    `a` [H, W, C] (validity `va`), per-channel means over the joint mask w = mt * va, as scc-loc's
    template_ncc: cov / sqrt(var_a var_t). Returns [H - th + 1, W - tw + 1]; -1 where the joint
    weight is below `min_weight` or a side is flat."""
    a = a * va[..., None]
    t = t * mt[..., None]
    n = _corr(va, mt)
    c = a.shape[2]
    sat = _corr(a, t)
    saa = _corr((a * a).sum(axis=2), mt)
    stt = _corr(va, (t * t).sum(axis=2))
    ca = np.zeros_like(n)
    ct = np.zeros_like(n)
    cat = np.zeros_like(n)
    for k in range(c):
        sa = _corr(a[..., k], mt)
        st = _corr(va, t[..., k])
        ca += sa * sa
        ct += st * st
        cat += sa * st
    nn = np.maximum(n, 1e-9)
    va_ = saa - ca / nn
    vt_ = stt - ct / nn
    cov = sat - cat / nn
    ok = (n >= min_weight) & (va_ > 1e-8) & (vt_ > 1e-8)
    out = np.full(n.shape, -1.0, np.float32)
    out[ok] = cov[ok] / np.sqrt(va_[ok] * vt_[ok])
    return out


def parabola(l, c, r):
    d = l - 2.0 * c + r
    if d < -1e-9:
        return float(np.clip(0.5 * (l - r) / d, -0.5, 0.5))
    return 0.0


def subpixel_peak(s, y, x):
    h, w = s.shape
    dx = parabola(s[y, x - 1], s[y, x], s[y, x + 1]) if 0 < x < w - 1 and s[y, x - 1] > -1 and s[y, x + 1] > -1 else 0.0
    dy = parabola(s[y - 1, x], s[y, x], s[y + 1, x]) if 0 < y < h - 1 and s[y - 1, x] > -1 and s[y + 1, x] > -1 else 0.0
    return dx, dy


# ----------------------------------------------------------------------------------------------
# The localizer
# ----------------------------------------------------------------------------------------------
class Params:
    stride = 8  # retrieval descriptor cell, canvas pixels
    retrieval_downsample = 1  # describe the canvas at 1/N resolution (sigma, cell in proportion)
    bins = 9
    sigma = 2.0
    eps = 0.05
    min_overlap = 0.5
    covered = 0.99
    nms_tile_share = 0.5
    rectify = True
    scales = SCALES  # retrieval's scale hypotheses, as sccloc's retrieval.structural.scales
    # matching
    match_px_per_map_px = 1.0  # working resolution of the guided stage, px per map px
    min_query_side = 0  # or: upsample until the query's shorter side has this many pixels
    prior_radius_cells = 2.0  # retrieval placement uncertainty, descriptor cells
    global_pool = 2  # descriptor cell of the global residual search, map pixels
    residual_rotations = [-2.5, 0.0, 2.5]  # global stage, degrees, around the candidate
    residual_scales = [0.95, 1.0, 1.05]
    template_half = 8  # guided template half-size, working pixels
    grid = 6  # guided grid spacing, working pixels
    radius = 4  # guided search radius after the global stage, working pixels
    passes = 2  # guided passes (the second re-warps with the first pass's homography, radius 3)
    min_zncc = 0.2
    homography_px = 3.0
    min_matches = 8
    pitch_prior = True  # the refinement's pitch prior (lambda_pitch = 15/deg)


def search_area(reg, pe, pn, side):
    x0, y0, res = reg.ref_t
    px, py = reg.utm_to_pixel(pe, pn)
    mw, mh = reg.ref_size
    if not (0 <= px < mw and 0 <= py < mh):
        raise ValueError("position prior off the map")
    half = side / 2.0
    ax, ay = reg.utm_to_pixel(pe - half, pn + half)
    s = max(int(math.floor(side / res)), 1)
    c0, r0 = int(math.floor(ax)), int(math.floor(ay))
    c1, r1 = min(c0 + s, mw), min(r0 + s, mh)
    c0, r0 = max(c0, 0), max(r0, 0)
    return c0, r0, c1 - c0, r1 - r0


def rotate_geometry(col, row, w, h, yaw):
    s, c = math.sin(math.radians(yaw)), math.cos(math.radians(yaw))
    cw = max(math.ceil((w * abs(c) + h * abs(s)) - 1e-9), 1)
    ch = max(math.ceil((w * abs(s) + h * abs(c)) - 1e-9), 1)
    mx, my = col + w / 2.0, row + h / 2.0
    rx, ry = cw / 2.0, ch / 2.0
    to_map = np.array([[c, -s, mx - (c * rx - s * ry)], [s, c, my - (s * rx + c * ry)], [0, 0, 1.0]])
    return int(cw), int(ch), to_map


def block_size(qw, qh, gsd, res, canvas):
    b = int(math.ceil(max(min(qw, qh) * gsd * TILE_S_GSD / res, 0.0)))
    b += b % 2

    def fit(dim):
        v = b
        if v >= dim:
            v = max(dim - 2, 0)
        return max(v, TILE_MIN_BLOCK)

    return fit(canvas[0]), fit(canvas[1])


LAMBDA_ROLL = 1000.0  # the authors' roll residual weight (paper table)
LAMBDA_PITCH = 15.0  # per degree of pitch (paper table)


def signed_pitch(r):
    """Elevation (deg) of the optical axis measured against the image-up heading (scc-loc's
    refine::signed_pitch: -90 at nadir, the authors' value for a camera tilted toward its image's
    up side, -90 - tilt for the mirrored pose)."""
    fw, up = r[2], -r[1]
    g = np.array([fw[0] + up[0], fw[1] + up[1], 0.0])
    gn = np.linalg.norm(g)
    if gn < 1e-12:
        return math.degrees(math.atan2(fw[2], math.hypot(fw[0], fw[1])))
    return math.degrees(math.atan2(fw[2], float(fw @ (g / gn))))


def refine_pose(obj, img, K, rvec, c0, pitch_prior, iters=50):
    """The physically constrained refinement of the paper (the authors' cost): Levenberg-Marquardt
    over (rotation vector, camera centre) of the reprojection residuals (px) plus
    lambda_roll * (camera x axis)_z and lambda_pitch * (pitch - telemetry pitch) in degrees.
    Numeric Jacobian. Returns (R world->camera, C, mean reprojection error px) or None."""
    x = np.r_[np.asarray(rvec, float).ravel(), np.asarray(c0, float).ravel()]

    def resid(p):
        r, _ = cv2.Rodrigues(p[:3])
        pc = (obj - p[3:]) @ r.T
        z = pc[:, 2]
        if np.any(z <= 1e-6):
            return None
        u = K[0, 0] * pc[:, 0] / z + K[0, 2] - img[:, 0]
        v = K[1, 1] * pc[:, 1] / z + K[1, 2] - img[:, 1]
        pri = [LAMBDA_ROLL * r[0, 2]]
        if pitch_prior is not None:
            pri.append(LAMBDA_PITCH * (signed_pitch(r) - pitch_prior))
        return np.concatenate([u, v, pri])

    r = resid(x)
    if r is None:
        return None
    cost = float(r @ r)
    lam = 1e-4
    steps = np.array([1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4])
    converged = False
    for _ in range(iters):
        J = np.empty((len(r), 6))
        for k in range(6):
            dx = np.zeros(6)
            dx[k] = steps[k]
            rp, rm = resid(x + dx), resid(x - dx)
            if rp is None or rm is None:
                return None
            J[:, k] = (rp - rm) / (2 * steps[k])
        H = J.T @ J
        g = J.T @ r
        for _ in range(12):
            try:
                d = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), g)
            except np.linalg.LinAlgError:
                return None
            rn = resid(x + d)
            if rn is not None and float(rn @ rn) <= cost:
                break
            lam *= 10
        else:
            converged = True  # no descent left: a minimum
            break
        x = x + d
        cn = float(rn @ rn)
        rel = (cost - cn) / max(cost, 1e-300)
        r, cost = rn, cn
        lam = max(lam / 10, 1e-12)
        if rel < 1e-12 or np.linalg.norm(d) < 1e-10:
            converged = True
            break
    if not converged:
        return None
    rm, _ = cv2.Rodrigues(x[:3])
    n = len(obj)
    return rm, x[3:], float(np.mean(np.hypot(r[:n], r[n:2 * n])))


def attitude(r):
    """(yaw, pitch, roll) in degrees of a world -> camera rotation (scc-loc's CameraPose::attitude)."""
    rwc = r.T
    up = -rwc[:, 1]
    yaw = math.degrees(math.atan2(up[0], up[1]))
    roll = math.degrees(math.asin(max(-1.0, min(1.0, rwc[2, 0]))))
    return yaw, signed_pitch(r), roll


class Peer:
    def __init__(self, reg, p=Params()):
        self.reg = reg
        self.p = p

    # -- retrieval -----------------------------------------------------------------------------
    def retrieve(self, q, K, gsd, prior, times):
        p, reg = self.p, self.reg
        t0 = time.perf_counter()
        col, row, w, h = search_area(reg, prior[0], prior[1], SEARCH_SIDE_M)
        cw, ch, to_map = rotate_geometry(col, row, w, h, q["yaw"])
        win = reg.ref_grey[row: row + h, col: col + w]
        # canvas -> window pixel: to_map then the shift to the window's corner
        h_c2w = _t(-col, -row) @ to_map
        canvas = warp_inv(win, h_c2w, (cw, ch))
        valid = warp_inv(np.ones_like(win), h_c2w, (cw, ch))
        valid = (valid >= 0.5).astype(np.float32)
        res = reg.ref_t[2]
        block = block_size(q["width"], q["height"], gsd_of(intrinsics(q["cam_size"], q["focal_len"], q["width"], q["height"]), q["rel_height"], q["pitch"]), res, (cw, ch))
        tile_side = float(min(block))
        times["search_area"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        # optional: describe the canvas and the templates at 1/ds of the canvas resolution
        # (sigma and cell in proportion); ds = 1 is scc-loc's descriptor
        ds = p.retrieval_downsample
        if p.stride % ds:
            raise ValueError(f"retrieval_downsample {ds} must divide the stride {p.stride}")
        if ds > 1:
            cwd, chd = cw // ds, ch // ds
            canvas = cv2.resize(canvas[: chd * ds, : cwd * ds], (cwd, chd), interpolation=cv2.INTER_AREA)
            valid = cv2.resize(valid[: chd * ds, : cwd * ds], (cwd, chd), interpolation=cv2.INTER_AREA)
            valid = (valid >= 0.999).astype(np.float32)
            to_map = to_map @ np.diag([float(ds), float(ds), 1.0])
        s = p.stride // ds
        sigma = p.sigma / ds
        cdesc = pool(cfog(standardise(canvas, valid), p.bins, sigma, p.eps), s)
        cvalid = (pool(valid, s) >= p.covered).astype(np.float32)
        chh, cww = cvalid.shape
        # the query: standardised, onto the ground plane (pitch and height priors)
        qg = standardise(q["grey"])
        qh_, qw_ = qg.shape
        rect = ground_rectification(K, qw_, qh_, q["pitch"], q["rel_height"], gsd) if p.rectify else None
        if rect is not None:
            h_r2q, rw, rh = rect
            rq = warp_inv(qg, h_r2q, (rw, rh))
            rv = warp_inv(np.ones_like(qg), h_r2q, (rw, rh))
        else:
            h_r2q, rw, rh = np.eye(3), qw_, qh_
            rq, rv = qg, np.ones_like(qg)
        q2c = gsd / res / ds
        surfaces = []
        for m in p.scales:
            k = q2c * m
            sw, sh = max(int(round(rw * k)), 8), max(int(round(rh * k)), 8)
            interp = cv2.INTER_AREA if k < 1 else cv2.INTER_LINEAR
            qs = cv2.resize(rq, (sw, sh), interpolation=interp)
            vs = cv2.resize(rv, (sw, sh), interpolation=interp)
            for d in HEADING_OFFSETS_DEG:
                sn, cs = math.sin(math.radians(d)), math.cos(math.radians(d))
                ow = int(math.ceil(sw * abs(cs) + sh * abs(sn)))
                oh = int(math.ceil(sw * abs(sn) + sh * abs(cs)))
                # output -> source: q = c_q + R_cw^T (t - c_t)
                a = _t(sw / 2.0, sh / 2.0) @ rot_cw(-d) @ _t(-ow / 2.0, -oh / 2.0)
                tq = warp_inv(qs, a, (ow, oh))
                tm = warp_inv(vs, a, (ow, oh))
                if ow // s == 0 or oh // s == 0:
                    continue
                tdesc = pool(cfog(tq, p.bins, sigma, p.eps), s)
                tmask = (pool(tm, s) >= p.covered).astype(np.float32)
                th, tw = tmask.shape
                cells = float(tmask.sum())
                # zero padding: partial overlaps down to min_overlap stay scored
                py_, px_ = th // 2, tw // 2
                A = cv2.copyMakeBorder(cdesc, py_, py_, px_, px_, cv2.BORDER_CONSTANT, value=0)
                V = cv2.copyMakeBorder(cvalid, py_, py_, px_, px_, cv2.BORDER_CONSTANT, value=0)
                if A.ndim == 2:
                    A = A[..., None]
                sc = masked_ncc(A, V, tdesc, tmask, max(cells * p.min_overlap, 1.0))
                # result (i, j): template top-left at canvas cell (j - px_, i - py_); its centre
                # (canvas px) = (j - px_) * s + ow / 2
                surfaces.append((sc, px_, py_, ow, oh, d, m, sw, sh))
        # best-of-hypotheses on the canvas cell grid (cell of the template centre)
        best = np.full((chh, cww), -1.0, np.float32)
        arg = np.full((chh, cww), -1, np.int32)
        for hi, (sc, px_, py_, ow, oh, d, m, sw, sh) in enumerate(surfaces):
            ox = int(math.floor(ow / 2.0 / s))
            oy = int(math.floor(oh / 2.0 / s))
            # result index i -> centre cell (i - py_) + oy
            ys, xs = sc.shape
            y0, x0 = oy - py_, ox - px_
            ya, yb = max(0, -y0), min(ys, chh - y0)
            xa, xb = max(0, -x0), min(xs, cww - x0)
            if ya >= yb or xa >= xb:
                continue
            sub = sc[ya:yb, xa:xb]
            dst = best[ya + y0: yb + y0, xa + x0: xb + x0]
            upd = sub > dst
            dst[upd] = sub[upd]
            arg[ya + y0: yb + y0, xa + x0: xb + x0][upd] = hi
        radius = max(p.nms_tile_share * tile_side / p.stride, 1.0)
        flat = np.argsort(-best, axis=None)
        picked = []
        for i in flat:
            if best.flat[i] <= -1.0 or len(picked) >= TOP_N:
                break
            y, x = divmod(int(i), cww)
            if all(math.hypot(x - px, y - py) > radius for px, py in picked):
                picked.append((x, y))
        cands = []
        for x, y in picked:
            hi = int(arg[y, x])
            sc, px_, py_, ow, oh, d, m, sw, sh = surfaces[hi]
            ox, oy = int(math.floor(ow / 2.0 / s)), int(math.floor(oh / 2.0 / s))
            ri, rj = y - oy + py_, x - ox + px_
            dx, dy = subpixel_peak(sc, ri, rj)
            # template centre on the canvas, px
            cx = (rj + dx - px_) * s + ow / 2.0
            cy = (ri + dy - py_) * s + oh / 2.0
            # rectified query px -> canvas px
            h_r2c = _t(cx, cy) @ rot_cw(d) @ np.diag([sw / rw, sh / rh, 1.0]) @ _t(-rw / 2.0, -rh / 2.0)
            h_q2map = to_map @ h_r2c @ np.linalg.inv(h_r2q)
            cmx, cmy = apply_h(to_map, [(cx, cy)])[0]
            cands.append({
                "score": float(sc[ri, rj]), "heading_offset_deg": d, "scale": m,
                "centre_map": (cmx, cmy), "tile_centre_utm": reg.pixel_to_utm(cmx, cmy),
                "tile_side_m": tile_side * m * res, "h_q2map": h_q2map,
            })
        times["retrieval"] = time.perf_counter() - t0
        return cands, (col, row, w, h)

    # -- guided matching -----------------------------------------------------------------------
    def match(self, q, qg, h_q2map, uncertainty_map_px, back_to_telemetry=None):
        """Query pixel <-> map pixel matches for one candidate (moving = query, fixed = map).
        `back_to_telemetry` = (rotation deg, scale) undoing the candidate's retrieval hypothesis:
        the global stage tries it too."""
        p, reg = self.p, self.reg
        qh_, qw_ = qg.shape
        f = p.match_px_per_map_px
        # the query footprint on the map
        corners = np.array([(0, 0), (qw_, 0), (qw_, qh_), (0, qh_)], float)
        hq = np.c_[corners, np.ones(4)] @ h_q2map.T
        if np.any(hq[:, 2] <= 0):
            raise ValueError("footprint crosses the horizon")
        fp = hq[:, :2] / hq[:, 2:3]
        if p.min_query_side:
            side = min(np.linalg.norm(fp[1] - fp[0]), np.linalg.norm(fp[3] - fp[0]))
            f = max(f, p.min_query_side / max(side, 1.0))
        r0 = uncertainty_map_px + 2  # map px
        # room for the residual scale (+-10 %) and the search
        ext = 0.1 * float(np.max(np.linalg.norm(fp - fp.mean(axis=0), axis=1)))
        margin = r0 + ext + p.template_half / f + 4
        x0, y0 = np.floor(fp.min(axis=0) - margin)
        x1, y1 = np.ceil(fp.max(axis=0) + margin)
        mw, mh = reg.ref_size
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, mw), min(y1, mh)
        if x1 - x0 < 16 or y1 - y0 < 16:
            raise ValueError("footprint off the map")
        ones = np.ones_like(qg)
        # the descriptor sees the zero fill outside the frame within ~3 sigma of its edge
        erode = np.ones((2 * int(math.ceil(3 * p.sigma)) + 1,) * 2, np.uint8)

        def warp_query(h, size):
            hi = np.linalg.inv(h)
            wv = (warp_inv(ones, hi, size) >= 0.99).astype(np.uint8)
            return warp_inv(qg, hi, size), cv2.erode(wv, erode).astype(np.float32)

        # global stage, at map resolution on descriptors pooled by `global_pool`: residual
        # rotation/scale about the footprint centre (and back to the telemetry's heading and
        # scale), translation by one masked FFT correlation of the whole warped footprint
        W1, H1 = int(x1 - x0), int(y1 - y0)
        h_c2m = _t(x0, y0)
        mcrop1 = reg.ref_grey[int(y0): int(y1), int(x0): int(x1)]
        gp = p.global_pool
        mdg = pool(cfog(standardise(mcrop1), p.bins, p.sigma, p.eps), gp)
        h_q2c = np.linalg.inv(h_c2m) @ h_q2map
        cq = apply_h(h_q2c, [(qw_ / 2.0, qh_ / 2.0)])[0]
        R = int(math.ceil(r0 / gp))
        Hg, Wg = mdg.shape[:2]
        hyps = [(dg, sc) for dg in p.residual_rotations for sc in p.residual_scales]
        if back_to_telemetry is not None and all(abs(back_to_telemetry[0] - dg) > 1e-6 or abs(back_to_telemetry[1] - sc) > 1e-6 for dg, sc in hyps):
            hyps.append(back_to_telemetry)
        best = None
        for deg, sc in hyps:
            hr = _t(cq[0], cq[1]) @ rot_cw(deg) @ np.diag([sc, sc, 1.0]) @ _t(-cq[0], -cq[1]) @ h_q2c
            wq, wv = warp_query(hr, (W1, H1))
            Tf = pool(cfog(wq, p.bins, p.sigma, p.eps), gp)
            Mf = (pool(wv, gp) >= 0.99).astype(np.float32)
            ys, xs = np.nonzero(Mf)
            if len(ys) < 16:
                continue
            bx0, bx1, by0, by1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
            T = Tf[by0:by1, bx0:bx1]
            M = Mf[by0:by1, bx0:bx1]
            # search window: the box shifted by +-R cells
            sx0, sy0 = bx0 - R, by0 - R
            A = mdg[max(sy0, 0): by1 + R, max(sx0, 0): bx1 + R]
            padl, padt = max(-sx0, 0), max(-sy0, 0)
            padr = max(bx1 + R - Wg, 0)
            padb = max(by1 + R - Hg, 0)
            A = cv2.copyMakeBorder(A, padt, padb, padl, padr, cv2.BORDER_CONSTANT, value=0)
            V = np.zeros(A.shape[:2], np.float32)
            V[padt: A.shape[0] - padb, padl: A.shape[1] - padr] = 1.0
            s_ = masked_ncc(A, V, T, M, 0.5 * M.sum())
            iy, ix = np.unravel_index(int(np.argmax(s_)), s_.shape)
            v = float(s_[iy, ix])
            if best is None or v > best[0]:
                dx, dy = subpixel_peak(s_, iy, ix)
                best = (v, (ix + dx - R) * gp, (iy + dy - R) * gp, hr, (deg, sc))
        if best is None:
            raise ValueError("the warped footprint has no valid pixels")
        _, tx, ty, hr, hyp = best
        # the guided stage at f working px per map px
        W, H = int((x1 - x0) * f), int((y1 - y0) * f)
        if W * H > 4e6:
            raise ValueError(f"working crop too large ({W}x{H})")
        h_w2m = h_c2m @ np.diag([1.0 / f, 1.0 / f, 1.0])  # working px -> map px
        mcrop = warp_inv(reg.ref_grey, h_w2m, (W, H))
        mdesc = cfog(standardise(mcrop), p.bins, p.sigma, p.eps)
        h = np.diag([f, f, 1.0]) @ _t(tx, ty) @ hr  # query -> working px
        stats = [{"global_ncc": round(best[0], 3), "global_shift": [round(tx, 2), round(ty, 2)], "global_hyp": list(hyp)}]
        # guided grid passes
        t = p.template_half
        box = 2 * t + 1
        matches = None
        for pss in range(p.passes):
            rad = p.radius if pss == 0 else 3
            wq, wv = warp_query(h, (W, H))
            qd = cfog(wq, p.bins, p.sigma, p.eps)
            inside = cv2.boxFilter((wv >= 0.99).astype(np.float32), -1, (box, box), normalize=True, borderType=cv2.BORDER_CONSTANT) >= 0.999
            # window statistics of the map descriptor for the ZNCC denominators
            kk = 2 * t + 1
            s1 = cv2.boxFilter(mdesc, -1, (kk, kk), normalize=False, borderType=cv2.BORDER_CONSTANT)
            s2 = cv2.boxFilter((mdesc * mdesc).sum(axis=2), -1, (kk, kk), normalize=False, borderType=cv2.BORDER_CONSTANT)
            nwin = float(kk * kk)
            var_m = s2 - (s1 * s1).sum(axis=2) / nwin
            qpts, mpts, zs = [], [], []
            n_in = n_low = n_edge = 0
            g = p.grid
            for y in range(t + rad, H - t - rad, g):
                for x in range(t + rad, W - t - rad, g):
                    if not inside[y, x]:
                        continue
                    n_in += 1
                    T = qd[y - t: y + t + 1, x - t: x + t + 1]
                    T = T - T.mean(axis=(0, 1), keepdims=True)
                    tn = float(np.sqrt((T * T).sum()))
                    if tn < 1e-6:
                        continue
                    A = mdesc[y - t - rad: y + t + rad + 1, x - t - rad: x + t + rad + 1]
                    num = _corr(A, T)
                    vm = var_m[y - rad: y + rad + 1, x - rad: x + rad + 1]
                    zz = num / (tn * np.sqrt(np.maximum(vm, 1e-9)))
                    iy, ix = np.unravel_index(int(np.argmax(zz)), zz.shape)
                    z = float(zz[iy, ix])
                    if z < p.min_zncc:
                        n_low += 1
                        continue
                    if iy in (0, 2 * rad) or ix in (0, 2 * rad):
                        n_edge += 1
                        continue
                    dx, dy = subpixel_peak(zz, iy, ix)
                    qpts.append((x + 0.5, y + 0.5))
                    mpts.append((x + 0.5 + ix - rad + dx, y + 0.5 + iy - rad + dy))
                    zs.append(z)
            if len(qpts) < p.min_matches:
                raise ValueError(f"guided stage: {len(qpts)} template matches")
            qpts, mpts = np.array(qpts), np.array(mpts)
            hf, inl = cv2.findHomography(qpts, mpts, cv2.USAC_MAGSAC, p.homography_px, maxIters=5000, confidence=0.9999)
            if hf is None or inl is None or int(inl.sum()) < p.min_matches:
                raise ValueError(f"guided stage: no homography from {len(qpts)} matches")
            inl = inl.ravel().astype(bool)
            stats.append({"templates": n_in, "low_zncc": n_low, "at_edge": n_edge, "matches": len(qpts), "inliers": int(inl.sum())})
            # back to query and map pixels
            hw2q = np.linalg.inv(h)
            matches = (apply_h(hw2q, qpts[inl]), apply_h(h_w2m, mpts[inl]), len(qpts), stats)
            h = hf @ h
        return matches

    # -- pose ----------------------------------------------------------------------------------
    def pose(self, q, K, qpts, mpts):
        world = self.reg.world_at(mpts[:, 0], mpts[:, 1])
        ok = np.isfinite(world).all(axis=1)
        world, qpts = world[ok], qpts[ok]
        if len(world) < 4:
            raise ValueError(f"PnP needs 4 correspondences, found {len(world)}")
        o = world.mean(axis=0)
        obj = world - o
        okp, rvec, tvec, inl = cv2.solvePnPRansac(obj, qpts.astype(np.float64), K, None, flags=cv2.USAC_MAGSAC, reprojectionError=PNP_THRESHOLD_PX, iterationsCount=PNP_ITERATIONS, confidence=PNP_CONFIDENCE)
        if not okp or inl is None or len(inl) < MIN_INLIERS:
            raise ValueError(f"PnP: {0 if inl is None else len(inl)} inliers")
        inl = inl.ravel()
        Rm, _ = cv2.Rodrigues(rvec)
        c0 = (-Rm.T @ tvec).ravel()
        r = refine_pose(obj[inl], qpts[inl], K, rvec, c0, q["pitch"] if self.p.pitch_prior else None)
        if r is None:
            raise ValueError("refinement did not converge")
        rm, c, reproj = r
        yaw, pitch, _ = attitude(rm)
        return {"centre": c + o, "yaw": yaw, "pitch": pitch, "inliers": int(len(inl)), "reproj": reproj, "correspondences": int(len(world))}

    # -- one query -----------------------------------------------------------------------------
    def localize(self, q, prior):
        times = {}
        t_all = time.perf_counter()
        c_all = time.process_time()
        qg_raw = q["grey"]
        qh_, qw_ = qg_raw.shape
        K = intrinsics(q["cam_size"], q["focal_len"], qw_, qh_)
        gsd = gsd_of(K, q["rel_height"], q["pitch"])
        cands, _ = self.retrieve(q, K, gsd, prior, times)
        qg = standardise(qg_raw)
        tm = tp = 0.0
        unc = self.p.prior_radius_cells * self.p.stride  # canvas px = map px
        for c in cands:
            t0 = time.perf_counter()
            try:
                qpts, mpts, raw, c["guided"] = self.match(q, qg, c["h_q2map"], unc, (-c["heading_offset_deg"], 1.0 / c["scale"]))
                c["raw_matches"] = raw
                c["filtered_matches"] = len(qpts)
            except (ValueError, IndexError, cv2.error, np.linalg.LinAlgError) as e:
                c["failure"] = f"matching: {e}"
                tm += time.perf_counter() - t0
                continue
            tm += time.perf_counter() - t0
            t0 = time.perf_counter()
            try:
                c["pose"] = self.pose(q, K, qpts, mpts)
            except (ValueError, cv2.error, np.linalg.LinAlgError) as e:
                c["failure"] = f"pose: {e}"
            tp += time.perf_counter() - t0
        times["matching"] = tm
        times["pose"] = tp
        t0 = time.perf_counter()
        posed = [i for i, c in enumerate(cands) if "pose" in c]
        sel = max(posed, key=lambda i: (cands[i]["pose"]["inliers"], -cands[i]["pose"]["reproj"])) if posed else None
        times["selection"] = time.perf_counter() - t0
        return cands, sel, times, time.perf_counter() - t_all, time.process_time() - c_all


# ----------------------------------------------------------------------------------------------
# Evaluation
# ----------------------------------------------------------------------------------------------
def summarize(records, adapter):
    n = len(records)
    failures = sum(1 for r in records if r["predicted"] is None)
    errs = [min(r["error_m"], FAILURE_ERROR_M) if r["error_m"] is not None and math.isfinite(r["error_m"]) else FAILURE_ERROR_M for r in records if r["truth"] is not None]
    m = len(errs)
    pct = lambda k, t: 0.0 if t == 0 else 100.0 * k / t  # noqa: E731
    acc = lambda rad: pct(sum(1 for e in errs if e <= rad), m)  # noqa: E731
    mean = sum(errs) / m if m else 0.0
    sd = math.sqrt(sum((e - mean) ** 2 for e in errs) / m) if m else 0.0
    s = sorted(errs)
    median = 0.0 if m == 0 else (s[m // 2] if m % 2 else 0.5 * (s[m // 2 - 1] + s[m // 2]))
    wt = [r for r in records if r["truth"] is not None]
    recall = {str(k): pct(sum(1 for r in wt if any(x < PDE_HIT for x in r["pde_ranked"][:k])), len(wt)) for k in RECALL_NS}
    stages = {}
    for r in records:
        for k, v in r["stage_time_s"].items():
            stages[k] = stages.get(k, 0.0) + v
    return {
        "n_queries": n,
        "failures": failures,
        "recall_at": dict(sorted(recall.items())),
        "acc_at_5": acc(5.0),
        "acc_at_10": acc(10.0),
        "acc_at_20": acc(20.0),
        "mean_error_m": mean,
        "sd_error_m": sd,
        "median_error_m": median,
        "time_per_query_s": sum(r["time_s"] for r in records) / n if n else 0.0,
        "stage_time_s": {k: v / n for k, v in sorted(stages.items())} if n else {},
        "peak_device_bytes": 0,
        "adapter": adapter,
    }


def opt(v):
    return "" if v is None else f"{v:.6f}"


def write_outputs(out, records, summary):
    os.makedirs(out, exist_ok=True)
    stages = list(summary["stage_time_s"].keys())
    header = ["name", "pred_e", "pred_n", "pred_lat", "pred_lon", "pred_alt", "true_e", "true_n", "true_lat", "true_lon", "true_alt",
              "error_m", "retrieval_hit_at_5", "best_pde", "selected_rank", "reliability", "yaw_deg", "pitch_deg", "time_s"]
    header += [f"t_{s}" for s in stages] + ["error"]
    with open(os.path.join(out, "results.csv"), "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        for r in records:
            p, t = r["predicted"] or {}, r["truth"] or {}
            row = [r["name"]] + [opt(p.get(k)) for k in ("e", "n", "lat", "lon", "alt")] + [opt(t.get(k)) for k in ("e", "n", "lat", "lon", "alt")]
            row += [opt(r["error_m"]), str(r["retrieval_hit"]).lower(), opt(r["best_pde"]),
                    "" if r["selected_rank"] is None else str(r["selected_rank"]), opt(r["reliability"]), opt(r["yaw_deg"]), opt(r["pitch_deg"]), f"{r['time_s']:.6f}"]
            row += [opt(r["stage_time_s"].get(s)) for s in stages] + [r["error"] or ""]
            w.writerow(row)
    with open(os.path.join(out, "results.jsonl"), "w") as f:
        for r in records:
            f.write(json.dumps(r) + "\n")
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True, help="dataset root (Regions_params/, Data/)")
    ap.add_argument("--region", required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--limit", type=int, default=None, help="at most K queries, in metadata order")
    ap.add_argument("--out", default="out/peer_cfog")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="cv2.setNumThreads (default: all cores)")
    ap.add_argument("--seed", type=lambda s: int(s, 0), default=DEFAULT_PRIOR_SEED, help="prior seed (sccloc eval --prior-seed; default 0x5cc10c)")
    ap.add_argument("--prior-offset", type=float, default=PRIOR_OFFSET_M, help="prior half-width per axis, m (sccloc eval --prior-offset)")
    ap.add_argument("--noise-yaw", type=float, default=0.0, help="as sccloc eval --noise-yaw (same draws)")
    ap.add_argument("--noise-pitch", type=float, default=0.0)
    ap.add_argument("--noise-height-percent", type=float, default=0.0)
    ap.add_argument("--noise-seed", type=int, default=DEFAULT_NOISE_SEED)
    ap.add_argument("--match-scale", type=float, default=Params.match_px_per_map_px, help="working pixels per map pixel of the guided stage")
    ap.add_argument("--passes", type=int, default=Params.passes, help="guided passes")
    ap.add_argument("--no-rectify", action="store_true", help="retrieve with the unrectified query")
    ap.add_argument("--retrieval-downsample", type=int, default=1, help="describe the search area at 1/N resolution (1: scc-loc's descriptor; 2 or 4 for large maps)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override a Params field (tuning), e.g. --set grid=10")
    ap.add_argument("--print-priors", action="store_true", help="print each query's prior (UTM E, N) and exit")
    ap.add_argument("--quiet", "-q", action="store_true")
    a = ap.parse_args(argv)

    cv2.setNumThreads(a.threads)
    cv2.setRNGSeed(0)
    p = Params()
    p.match_px_per_map_px = a.match_scale
    p.passes = a.passes
    p.rectify = not a.no_rectify
    p.retrieval_downsample = a.retrieval_downsample
    for kv in a.set:
        k, _, v = kv.partition("=")
        if not hasattr(Params, k):
            ap.error(f"--set: no parameter {k!r}")
        setattr(p, k, type(getattr(Params, k))(json.loads(v)) if not isinstance(getattr(Params, k), list) else json.loads(v))
    reg = Region(a.root, a.region)
    queries = load_queries(a.root, a.split, a.region)
    if a.limit is not None:
        queries = queries[: a.limit]
    peer = Peer(reg, p)
    adapter = f"OpenCV {cv2.__version__} + numpy {np.__version__} (CPU, {a.threads} threads)"
    records = []
    n = len(queries)
    for i, q in enumerate(queries):
        rec = {"name": q["name"], "truth": None, "predicted": None, "error_m": None, "pde_ranked": [], "selected_rank": None,
               "reliability": None, "yaw_deg": None, "pitch_deg": None, "stage_time_s": {}, "time_s": 0.0, "error": q["error"],
               "candidates": [], "telemetry": None, "prior": None}
        if q["error"] is None:
            te, tn = wgs84_to_utm(q["lat"], q["lon"], reg.zone)
            rec["truth"] = {"e": te, "n": tn, "lat": q["lat"], "lon": q["lon"], "alt": q["abs_height"]}
            meta = dict(q)
            if a.noise_yaw > 0 or a.noise_pitch > 0:
                r = noise_rng(q["name"], a.noise_seed)
                meta["yaw"] += r.uniform(-a.noise_yaw, a.noise_yaw)
                meta["pitch"] = min(max(meta["pitch"] + r.uniform(-a.noise_pitch, a.noise_pitch), -90.0), -1e-3)
            if a.noise_height_percent > 0:
                r = noise_rng(q["name"], a.noise_seed ^ HEIGHT_NOISE_STREAM)
                dh = meta["rel_height"] * r.uniform(-a.noise_height_percent, a.noise_height_percent) / 100.0
                meta["rel_height"] = max(meta["rel_height"] + dh, 1.0)
                meta["abs_height"] += dh
            rec["telemetry"] = {"yaw_deg": meta["yaw"], "pitch_deg": meta["pitch"], "rel_height_m": meta["rel_height"]}
            pe, pn = evaluation_prior(q["name"], te, tn, a.prior_offset, a.seed)
            # clamp to the map (sccloc eval's clamp_to_map)
            px, py = reg.utm_to_pixel(pe, pn)
            w, h = reg.ref_size
            px, py = min(max(px, 0.5), max(w - 0.5, 0.5)), min(max(py, 0.5), max(h - 0.5, 0.5))
            prior = reg.pixel_to_utm(px, py)
            rec["prior"] = list(prior)
            if a.print_priors:
                print(f"{q['name']} {prior[0]:.6f} {prior[1]:.6f}")
                continue
            img = cv2.imread(q["image_path"], cv2.IMREAD_UNCHANGED)
            if img is None:
                rec["error"] = f"query {q['name']}: cannot read {q['image_path']}"
            else:
                meta["grey"] = to_grey(img)
                vc = view_centre_flat(te, tn, q["rel_height"], q["yaw"], q["pitch"])
                try:
                    cands, sel, times, dt, cpu = peer.localize(meta, prior)
                    rec["stage_time_s"], rec["time_s"], rec["cpu_time_s"] = times, dt, cpu
                    rec["pde_ranked"] = [math.hypot(vc[0] - c["tile_centre_utm"][0], vc[1] - c["tile_centre_utm"][1]) / max(c["tile_side_m"], 1e-9) for c in cands]
                    for k, c in enumerate(cands):
                        po = c.get("pose")
                        rec["candidates"].append({
                            "rank": k, "score": c["score"], "tile_centre_utm": list(c["tile_centre_utm"]), "tile_side_m": c["tile_side_m"],
                            "heading_offset_deg": c["heading_offset_deg"], "scale": c["scale"], "raw_matches": c.get("raw_matches", 0),
                            "filtered_matches": c.get("filtered_matches"), "position": None if po is None else list(map(float, po["centre"])),
                            "inliers": None if po is None else po["inliers"], "reprojection_error_px": None if po is None else po["reproj"],
                            "guided": c.get("guided"), "failure": c.get("failure")})
                    if sel is None:
                        rec["error"] = f"query {q['name']}: no candidate yielded a valid pose (" + "; ".join(f"{k}: {c.get('failure', 'no pose')}" for k, c in enumerate(cands)) + ")"
                    else:
                        po = cands[sel]["pose"]
                        e, nn, alt = map(float, po["centre"])
                        lat, lon = utm_to_wgs84(e, nn, reg.zone)
                        rec["predicted"] = {"e": e, "n": nn, "lat": lat, "lon": lon, "alt": alt}
                        rec["error_m"] = math.hypot(e - te, nn - tn)
                        rec["selected_rank"] = sel
                        rec["yaw_deg"], rec["pitch_deg"] = po["yaw"], po["pitch"]
                except Exception as ex:  # noqa: BLE001 - a failure record, as sccloc eval's; the run goes on
                    rec["error"] = f"query {q['name']}: {type(ex).__name__}: {ex}"
        rec["retrieval_hit"] = any(x < PDE_HIT for x in rec["pde_ranked"][:5])
        rec["best_pde"] = min(rec["pde_ranked"]) if rec["pde_ranked"] else None
        records.append(rec)
        if not a.quiet:
            st = f"error {rec['error_m']:8.2f} m" if rec["error_m"] is not None else f"FAILED: {rec['error']}"
            print(f"[{i + 1:>4}/{n}] {q['name']:<28} {st}  ({rec['time_s']:.2f} s)", file=sys.stderr, flush=True)
    if a.print_priors:
        return 0
    s = summarize(records, adapter)
    write_outputs(a.out, records, s)
    cpu = sum(r.get("cpu_time_s", 0.0) for r in records) / max(len(records), 1)
    print(f"peer_cfog {a.region}: {s['n_queries']} queries, {s['failures']} failures, Recall@5 {s['recall_at']['5']:.1f} %, "
          f"Acc@5/10/20 {s['acc_at_5']:.1f}/{s['acc_at_10']:.1f}/{s['acc_at_20']:.1f} %, median {s['median_error_m']:.2f} m, "
          f"{s['time_per_query_s']:.2f} s/query wall, {cpu:.2f} s CPU ({a.threads} threads) -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
