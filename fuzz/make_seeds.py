#!/usr/bin/env python3
"""Writes the seed corpora of the fuzz targets (corpus/<target>/seed-*): small valid inputs,
generated or cut from the repository's demo scene, under libFuzzer's default 4 KiB length."""
import json
import os
import struct

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)


def put(target, name, data):
    d = os.path.join(HERE, "corpus", target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, "seed-" + name), "wb") as f:
        f.write(data if isinstance(data, bytes) else data.encode())


def geotiff(width, height, spp, bits, fmt, pixels, nodata=None, rows_per_strip=None, epsg=32649, geographic=False):
    """A little-endian strip TIFF with ModelPixelScale, ModelTiepoint and GeoKeys (the layout of
    scc_loc::geo::raster::write_geotiff)."""
    rps = rows_per_strip or height
    row_bytes = width * spp * bits // 8
    strips = [pixels[r * row_bytes:(r + rps) * row_bytes] for r in range(0, height, rps)]
    entries = []  # (tag, type, count, payload bytes)

    def tag(t, typ, values):
        fmtc = {3: "H", 4: "I", 12: "d", 2: "s"}[typ]
        if typ == 2:
            payload = values.encode() + b"\0"
            entries.append((t, typ, len(payload), payload))
        else:
            entries.append((t, typ, len(values), struct.pack("<%d%s" % (len(values), fmtc), *values)))

    photometric = 2 if spp >= 3 else 1
    data = b""
    base = 8
    offsets = []
    for s in strips:
        offsets.append(base + len(data))
        data += s
    tag(256, 3, [width])
    tag(257, 3, [height])
    tag(258, 3, [bits] * spp)
    tag(259, 3, [1])
    tag(262, 3, [photometric])
    tag(273, 4, offsets)
    tag(277, 3, [spp])
    tag(278, 3, [rps])
    tag(279, 4, [len(s) for s in strips])
    tag(284, 3, [1])
    tag(339, 3, [fmt] * spp)
    tag(33550, 12, [0.5, 0.5, 0.0])
    tag(33922, 12, [0.0, 0.0, 0.0, 694800.0, 3130700.0, 0.0])
    if geographic:
        # GTModelType = geographic (2), GeographicType = EPSG code.
        tag(34735, 3, [1, 1, 0, 3, 1024, 0, 1, 2, 1025, 0, 1, 1, 2048, 0, 1, epsg])
    else:
        tag(34735, 3, [1, 1, 0, 4, 1024, 0, 1, 1, 1025, 0, 1, 1, 3072, 0, 1, epsg, 3076, 0, 1, 9001])
    if nodata is not None:
        tag(42113, 2, nodata)
    if spp in (2, 4):
        tag(338, 3, [2])
    entries.sort()
    ifd_off = base + len(data) + (len(data) & 1)
    data += b"\0" * (len(data) & 1)
    extra_off = ifd_off + 2 + 12 * len(entries) + 4
    ifd = struct.pack("<H", len(entries))
    extra = b""
    for t, typ, count, payload in entries:
        if len(payload) <= 4:
            ifd += struct.pack("<HHI", t, typ, count) + payload.ljust(4, b"\0")
        else:
            ifd += struct.pack("<HHII", t, typ, count, extra_off + len(extra))
            extra += payload + b"\0" * (len(payload) & 1)
    ifd += struct.pack("<I", 0)
    return b"II*\0" + struct.pack("<I", ifd_off) + data + ifd + extra


put("tiff", "gray8", geotiff(5, 4, 1, 8, 1, bytes(range(20)), nodata="0", rows_per_strip=2))
put("tiff", "rgb8", geotiff(3, 3, 3, 8, 1, bytes(range(27))))
put("tiff", "rgba8", geotiff(2, 2, 4, 8, 1, bytes(range(16))))
put("tiff", "u16", geotiff(3, 2, 1, 16, 1, struct.pack("<6H", 0, 1000, 2000, 3000, 65535, 7)))
put("tiff", "f32-nan", geotiff(4, 3, 1, 32, 3, struct.pack("<12f", *[float("nan") if i % 5 == 0 else 50.0 + i for i in range(12)]), nodata="nan"))
put("tiff", "f32-nodata", geotiff(3, 3, 1, 32, 3, struct.pack("<9f", *[-9999.0 if i == 4 else 60.0 + i for i in range(9)]), nodata="-9999", rows_per_strip=1))
put("tiff", "f64-4326", geotiff(2, 2, 1, 64, 3, struct.pack("<4d", 1, 2, 3, 4), epsg=4326, geographic=True))

demo = open(os.path.join(REPO, "demo/scene/Regions_params/demo.yaml")).read()
put("region", "demo", demo)
put("region", "no-coordinates", "\n".join(l for l in demo.splitlines() if "COORDINATE" not in l and not l.startswith("  -")) + "\n")
put("region", "tags-only", "demo_HIGH_REF_PATH: ./Data/Reference_map/demo/ref.tif\ndemo_HIGH_DSM_PATH: ./Data/Reference_map/demo/dsm.tif\n")

meta = json.load(open(os.path.join(REPO, "demo/scene/Data/metadata/test_Thermal.json")))
put("metadata", "json", json.dumps(meta[:2], indent=1))
csv = open(os.path.join(REPO, "demo/scene/Data/Thermal-UAV/test/demo/p1/metadata.csv")).read().splitlines()
put("metadata", "csv", "\n".join(csv[:3]) + "\n")
put("metadata", "csv-quoted", csv[0] + ',note\n"a,b.JPG",28.28,112.98,175,115,-81,247,0,9.83,13.5,320,256,"x ""y"""\n')


def safetensors(tensors, metadata=None):
    header, data = {}, b""
    for name, (dtype, shape, raw) in tensors.items():
        header[name] = {"dtype": dtype, "shape": shape, "data_offsets": [len(data), len(data) + len(raw)]}
        data += raw
    if metadata:
        header["__metadata__"] = metadata
    h = json.dumps(header).encode()
    return struct.pack("<Q", len(h)) + h + data


def f32(n, start=0.0):
    return struct.pack("<%df" % n, *[start + 0.25 * i for i in range(n)])


put("safetensors", "two", safetensors({"a.weight": ("F32", [2, 3], f32(6)), "a.bias": ("F16", [3], struct.pack("<3H", 0x3C00, 0x4000, 0x0000))}, {"format": "pt"}))
put("safetensors", "bf16", safetensors({"x": ("BF16", [2, 2], struct.pack("<4H", 0x3F80, 0x4000, 0xC000, 0))}))
put("safetensors", "i64-bad", safetensors({"i": ("I64", [1], struct.pack("<q", 7))}))
# A DINOv2-shaped checkpoint in miniature: width 64 (one head), a 2x2 position grid, one block
# with a one-row FFN and 1x1 patches, so its configuration infers within 4 KiB.
d = 64
put("safetensors", "dinov2-tiny", safetensors({
    "cls_token": ("F32", [1, 1, d], f32(d)),
    "pos_embed": ("F32", [1, 5, d], f32(5 * d)),
    "register_tokens": ("F32", [1, 1, d], f32(d)),
    "patch_embed.proj.weight": ("F32", [d, 3, 1, 1], f32(d * 3)),
    "blocks.0.mlp.fc1.weight": ("F32", [1, d], f32(d)),
}))

put("config", "toml", "\0seed = 7\n[search]\nside_m = 600.0\n[retrieval]\ntop_n = 3\n\n--\npose.seed=3\nretrieval.top_n=2\n")
put("config", "yaml", "\1seed: 9\nsearch:\n  side_m: 400\n\n--\nsearch.side_m=500\n")
put("config", "empty-yaml", "\1")
