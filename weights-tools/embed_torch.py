#!/usr/bin/env python3
"""PyTorch reference for `sccloc embed`: runs the official DINOv2 architecture with weights from a
converted safetensors file on one image and writes the same tensors, so the two can be compared
(compare_embed.py).

Output (f32): `cls` [D] (x_norm_clstoken), `patch_tokens` [N, D] (x_norm_patchtokens, row-major
over the H/14 x W/14 grid), `gem` [D] (L2-normalised GeM, p = 4, clamp 1e-6), `cls_l2` [D], and
`input` [3, H, W] (the normalised tensor the model saw, to check preprocessing separately).

Preprocessing: the image is read with OpenCV unchanged (8- or 16-bit, grey or colour; BGR is
turned into RGB, grey replicated to 3 channels, alpha dropped), scaled to [0, 1] by 255 or
65535, optionally resized, then normalised with the ImageNet mean/std. Without --size the image
sides must be multiples of 14 and it is used as it is. With --size HxW:
  --resize pil-bicubic  PIL Image.resize(BICUBIC) (antialiased when shrinking) of each channel in
                        float ("F" mode), i.e. what torchvision's Resize does on PIL images;
  --resize bilinear     torch F.interpolate(bilinear, align_corners=False, antialias=False).

Example:
  python3 weights-tools/embed_torch.py --weights vitl14.safetensors --image q.png --size 336x448 \
      --out q_torch.safetensors
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402
from safetensors import safe_open  # noqa: E402
from safetensors.torch import load_file, save_file  # noqa: E402

import dinov2_common as dc  # noqa: E402

IMAGENET_MEAN = (0.485, 0.456, 0.406)  # torchvision / DINOv2 transforms
IMAGENET_STD = (0.229, 0.224, 0.225)


def read_rgb01(path: str) -> np.ndarray:
    """[H, W, 3] float32 in [0, 1]."""
    import cv2

    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise SystemExit(f"cannot read image {path}")
    if img.dtype == np.uint8:
        scale = 255.0
    elif img.dtype == np.uint16:
        scale = 65535.0
    else:
        raise SystemExit(f"{path}: unsupported pixel type {img.dtype}")
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    else:
        raise SystemExit(f"{path}: {img.shape[2]} channels")
    return img.astype(np.float32) / scale


def resize(img: np.ndarray, h: int, w: int, mode: str) -> np.ndarray:
    if mode == "pil-bicubic":
        from PIL import Image

        chans = [np.asarray(Image.fromarray(img[:, :, c], mode="F").resize((w, h), Image.BICUBIC))
                 for c in range(3)]
        return np.stack(chans, axis=2)
    t = torch.from_numpy(img).permute(2, 0, 1)[None]
    t = F.interpolate(t, size=(h, w), mode="bilinear", align_corners=False, antialias=False)
    return t[0].permute(1, 2, 0).numpy()


def load_model(weights: str, num_heads: int | None):
    sd = load_file(weights)
    with safe_open(weights, "pt") as f:
        meta = f.metadata() or {}
    if num_heads is None and "config" in meta:
        num_heads = json.loads(meta["config"]).get("num_heads")
    cfg = dc.infer_config(sd, num_heads=num_heads)
    model = dc.build_official(
        embed_dim=cfg["embed_dim"], depth=cfg["depth"], num_heads=cfg["num_heads"],
        img_size=cfg["img_size"], num_register_tokens=cfg["num_register_tokens"],
        ffn_layer=cfg["ffn_layer"], init_values=1.0 if cfg["layerscale"] else None,
    )
    sd = {k: v.float() for k, v in sd.items()}
    missing, unexpected = model.load_state_dict(sd, strict=False)
    if unexpected or [k for k in missing if k != "mask_token"]:
        raise SystemExit(f"{weights}: missing {missing}, unexpected {unexpected}")
    return model, cfg


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", required=True, help="DINOv2 safetensors in the official names (convert.py)")
    ap.add_argument("--image", required=True)
    ap.add_argument("--size", help="HxW, multiples of 14 (default: the image as it is)")
    ap.add_argument("--resize", choices=["pil-bicubic", "bilinear"], default="pil-bicubic")
    ap.add_argument("--num-heads", type=int)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    img = read_rgb01(args.image)
    if args.size:
        h, w = (int(v) for v in args.size.lower().split("x"))
        img = resize(img, h, w, args.resize)
    h, w = img.shape[:2]
    if h % dc.PATCH_SIZE or w % dc.PATCH_SIZE:
        raise SystemExit(f"image is {h}x{w}: sides must be multiples of {dc.PATCH_SIZE} (use --size)")
    x = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1)
    x = (x - torch.tensor(IMAGENET_MEAN)[:, None, None]) / torch.tensor(IMAGENET_STD)[:, None, None]

    model, cfg = load_model(args.weights, args.num_heads)
    with torch.inference_mode():
        out = model.forward_features(x[None])
    cls = out["x_norm_clstoken"][0]
    patches = out["x_norm_patchtokens"][0]
    tensors = {
        "cls": cls,
        "patch_tokens": patches,
        "gem": dc.gem_l2(patches[None])[0].float(),
        "cls_l2": dc.l2n(cls).float(),
        "input": x,
    }
    meta = dict(cfg, image=os.path.basename(args.image), input_hw=[h, w], resize=args.resize if args.size else None,
                torch_version=torch.__version__)
    save_file({k: v.float().contiguous() for k, v in tensors.items()}, args.out,
              metadata={"config": json.dumps(meta)})
    print(f"{args.out}: {h}x{w} -> {patches.shape[0]} patch tokens of {patches.shape[1]}")


if __name__ == "__main__":
    main()
