#!/usr/bin/env python3
"""Converts a DINOv2 checkpoint to safetensors in the official tensor names.

Inputs accepted:
  * an official `.pth` as published by facebookresearch (a flat state_dict, e.g.
    dinov2_vitl14_pretrain.pth, dinov2_vits14_reg4_pretrain.pth), or one wrapped under a
    "model", "state_dict" or "teacher" key; a training checkpoint's "backbone." / "module."
    prefixes, its heads (dino_head., ibot_head.) and chunked block names
    (blocks.{chunk}.{i}.*, block_chunks > 0) are handled;
  * a Hugging Face Dinov2Model / Dinov2WithRegistersModel checkpoint: a directory with
    model.safetensors or pytorch_model.bin (and config.json, from which num_heads is read), or
    one of those files directly.

The output holds exactly the tensors of the official state_dict (mask_token included when the
source has it), in f32 or f16, with __metadata__["config"] = the inferred configuration (JSON).
The file is reloaded and every tensor compared with the source (after the dtype cast).

Examples:
  python3 weights-tools/convert.py dinov2_vitl14_pretrain.pth dinov2_vitl14.safetensors
  python3 weights-tools/convert.py ./dinov2-small-hf/ dinov2_vits14_f16.safetensors --dtype f16
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import torch  # noqa: E402
from safetensors.torch import load_file, save_file  # noqa: E402

import dinov2_common as dc  # noqa: E402

DTYPES = {"f32": torch.float32, "f16": torch.float16}
WRAPPER_KEYS = ("model", "state_dict", "teacher")
TRAINING_PREFIXES = ("module.", "backbone.", "_orig_mod.")
HEAD_PREFIXES = ("dino_head.", "ibot_head.", "head.")
HF_PREFIXES = ("dinov2.", "model.")  # task models (Dinov2ForImageClassification) wrap the backbone
HF_WEIGHT_FILES = ("model.safetensors", "pytorch_model.bin")


class ConvertError(Exception):
    pass


# ------------------------------------------------------------------------------ loading


def _torch_load(path: str, trust_pickle: bool):
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises several types for refused pickles
        if not trust_pickle:
            raise ConvertError(
                f"{path}: torch.load(weights_only=True) refused it ({type(e).__name__}: {e}); "
                "if you trust the file, rerun with --trust-pickle"
            ) from e
        return torch.load(path, map_location="cpu", weights_only=False)


def _is_tensor_dict(d) -> bool:
    return isinstance(d, dict) and len(d) > 0 and all(isinstance(v, torch.Tensor) for v in d.values())


def load_source(path: str, trust_pickle: bool = False):
    """Returns (state_dict as found, layout 'official' | 'hf', hf_config dict or None)."""
    hf_config = None
    if os.path.isdir(path):
        cfg_path = os.path.join(path, "config.json")
        if os.path.exists(cfg_path):
            with open(cfg_path) as f:
                hf_config = json.load(f)
        for name in HF_WEIGHT_FILES:
            p = os.path.join(path, name)
            if os.path.exists(p):
                path = p
                break
        else:
            raise ConvertError(f"{path}: directory without {' or '.join(HF_WEIGHT_FILES)}")
    elif os.path.basename(path) in HF_WEIGHT_FILES:
        cfg_path = os.path.join(os.path.dirname(path), "config.json")
        if os.path.exists(cfg_path):
            with open(cfg_path) as f:
                hf_config = json.load(f)
    if path.endswith(".safetensors"):
        sd = load_file(path)
    else:
        obj = _torch_load(path, trust_pickle)
        sd = unwrap(obj, path)
    layout = "hf" if any(k.split(".", 1)[-1].startswith(("embeddings.", "encoder.layer."))
                         or k.startswith(("embeddings.", "encoder.layer.")) for k in sd) else "official"
    return sd, layout, hf_config


def unwrap(obj, path: str) -> dict:
    if _is_tensor_dict(obj):
        return obj
    if isinstance(obj, dict):
        for k in WRAPPER_KEYS:
            if k in obj and isinstance(obj[k], dict):
                inner = {kk: vv for kk, vv in obj[k].items() if isinstance(vv, torch.Tensor)}
                if inner:
                    return inner
    keys = list(obj.keys())[:10] if isinstance(obj, dict) else type(obj).__name__
    raise ConvertError(f"{path}: not a state_dict, nor one under {WRAPPER_KEYS} (top level: {keys})")


# ------------------------------------------------------------------------------ name mapping


_CHUNKED = re.compile(r"^blocks\.(\d+)\.(\d+)\.(.*)$")


def official_clean(sd: dict) -> tuple[dict, list[str]]:
    """Strips training prefixes, drops heads, and un-chunks block names. Returns (sd, notes)."""
    notes = []
    out = {}
    dropped = []
    for k, v in sd.items():
        name = k
        changed = True
        while changed:
            changed = False
            for p in TRAINING_PREFIXES:
                if name.startswith(p):
                    name = name[len(p):]
                    changed = True
        if name.startswith(HEAD_PREFIXES):
            dropped.append(k)
            continue
        m = _CHUNKED.match(name)
        if m:
            # block_chunks > 0: chunk c holds Identity placeholders then its blocks, so the second
            # index is already the global block index.
            name = f"blocks.{m.group(2)}.{m.group(3)}"
        if name in out:
            raise ConvertError(f"two source tensors map to '{name}' (second one: '{k}')")
        out[name] = v
    if dropped:
        notes.append(f"dropped {len(dropped)} head tensors ({dropped[0]}, ...)")
    return out, notes


# HF Dinov2 name -> official name. {i} is the block index. q/k/v are handled separately.
_HF_SIMPLE = [
    (r"embeddings\.cls_token", "cls_token"),
    (r"embeddings\.mask_token", "mask_token"),
    (r"embeddings\.position_embeddings", "pos_embed"),
    (r"embeddings\.register_tokens", "register_tokens"),
    (r"embeddings\.patch_embeddings\.projection\.(weight|bias)", r"patch_embed.proj.\1"),
    (r"encoder\.layer\.(\d+)\.norm1\.(weight|bias)", r"blocks.\1.norm1.\2"),
    (r"encoder\.layer\.(\d+)\.attention\.output\.dense\.(weight|bias)", r"blocks.\1.attn.proj.\2"),
    (r"encoder\.layer\.(\d+)\.attention\.o_proj\.(weight|bias)", r"blocks.\1.attn.proj.\2"),
    (r"encoder\.layer\.(\d+)\.layer_scale1\.lambda1", r"blocks.\1.ls1.gamma"),
    (r"encoder\.layer\.(\d+)\.norm2\.(weight|bias)", r"blocks.\1.norm2.\2"),
    (r"encoder\.layer\.(\d+)\.mlp\.fc1\.(weight|bias)", r"blocks.\1.mlp.fc1.\2"),
    (r"encoder\.layer\.(\d+)\.mlp\.fc2\.(weight|bias)", r"blocks.\1.mlp.fc2.\2"),
    # SwiGLU (use_swiglu_ffn, ViT-g): HF weights_in = official w12 (x1 then x2), weights_out = w3
    (r"encoder\.layer\.(\d+)\.mlp\.weights_in\.(weight|bias)", r"blocks.\1.mlp.w12.\2"),
    (r"encoder\.layer\.(\d+)\.mlp\.weights_out\.(weight|bias)", r"blocks.\1.mlp.w3.\2"),
    (r"encoder\.layer\.(\d+)\.mlp\.down_proj\.(weight|bias)", r"blocks.\1.mlp.w3.\2"),
    (r"encoder\.layer\.(\d+)\.layer_scale2\.lambda1", r"blocks.\1.ls2.gamma"),
    (r"layernorm\.(weight|bias)", r"norm.\1"),
]
# Hub files (and transformers < 5) name the attention inputs attention.attention.{query,key,value};
# transformers >= 5 holds them as attention.{q,k,v}_proj (and the output as attention.o_proj, the
# SwiGLU input as mlp.gate_proj + mlp.up_proj = the two halves of weights_in). Both are accepted.
_HF_QKV = re.compile(
    r"^encoder\.layer\.(\d+)\.attention\.(?:attention\.(query|key|value)|(q|k|v)_proj)\.(weight|bias)$"
)
_HF_QKV_PART = {"q": "query", "k": "key", "v": "value"}
_HF_GATE_UP = re.compile(r"^encoder\.layer\.(\d+)\.mlp\.(gate|up)_proj\.(weight|bias)$")
_HF_IGNORED = ("pooler.", "classifier.")  # not part of the backbone


def hf_to_official(sd: dict) -> tuple[dict, list[str]]:
    """Maps Hugging Face Dinov2 names to the official ones; query/key/value are concatenated
    in that order into attn.qkv (the official Attention splits qkv as q, k, v)."""
    notes = []
    out = {}
    qkv = {}
    gate_up = {}
    ignored = []
    unknown = []
    for k, v in sd.items():
        name = k
        for p in HF_PREFIXES:
            if name.startswith(p):
                name = name[len(p):]
                break
        if name.startswith(_HF_IGNORED):
            ignored.append(k)
            continue
        m = _HF_QKV.match(name)
        if m:
            part = m.group(2) or _HF_QKV_PART[m.group(3)]
            slot = qkv.setdefault((int(m.group(1)), m.group(4)), {})
            if part in slot:
                raise ConvertError(f"two source tensors for the {part} part of block {m.group(1)} (second one: '{k}')")
            slot[part] = v
            continue
        m = _HF_GATE_UP.match(name)
        if m:
            gate_up.setdefault((int(m.group(1)), m.group(3)), {})[m.group(2)] = v
            continue
        for pat, repl in _HF_SIMPLE:
            if re.fullmatch(pat, name):
                new = re.sub(pat, repl, name)
                if new in out:
                    raise ConvertError(f"two source tensors map to '{new}' (second one: '{k}')")
                out[new] = v
                break
        else:
            unknown.append(k)
    if unknown:
        raise ConvertError(f"{len(unknown)} Hugging Face tensors have no official name: {unknown[:8]}")
    for (i, kind), parts in sorted(qkv.items()):
        missing = [p for p in ("query", "key", "value") if p not in parts]
        if missing:
            raise ConvertError(
                f"encoder.layer.{i}.attention.attention.*.{kind}: missing {missing} (need query, key, value)"
            )
        shapes = {p: tuple(parts[p].shape) for p in ("query", "key", "value")}
        if len(set(shapes.values())) != 1:
            raise ConvertError(f"encoder.layer.{i}.attention.attention.*.{kind}: unequal shapes {shapes}")
        out[f"blocks.{i}.attn.qkv.{kind}"] = torch.cat([parts["query"], parts["key"], parts["value"]], 0)
    for (i, kind), parts in sorted(gate_up.items()):
        if set(parts) != {"gate", "up"}:
            raise ConvertError(f"encoder.layer.{i}.mlp.*_proj.{kind}: have {sorted(parts)}, need gate and up")
        name = f"blocks.{i}.mlp.w12.{kind}"
        if name in out:
            raise ConvertError(f"block {i}: both mlp.weights_in and mlp.gate_proj/up_proj present")
        # official SwiGLU: x1, x2 = w12(x).chunk(2); silu(x1) * x2  <=>  gate = x1, up = x2
        out[name] = torch.cat([parts["gate"], parts["up"]], 0)
    if ignored:
        notes.append(f"ignored {len(ignored)} non-backbone tensors ({ignored[0]}, ...)")
    return out, notes


# ------------------------------------------------------------------------------ validation


def expected_shapes(cfg: dict) -> dict:
    """Every tensor of the official state_dict for this configuration, with its shape."""
    d, p, c = cfg["embed_dim"], cfg["patch_size"], cfg["in_chans"]
    m, r, hid = cfg["pos_embed_grid"], cfg["num_register_tokens"], cfg["ffn_hidden"]
    e = {
        "patch_embed.proj.weight": (d, c, p, p),
        "patch_embed.proj.bias": (d,),
        "cls_token": (1, 1, d),
        "pos_embed": (1, 1 + m * m, d),
        "norm.weight": (d,),
        "norm.bias": (d,),
    }
    if cfg["has_mask_token"]:
        e["mask_token"] = (1, d)
    if r:
        e["register_tokens"] = (1, r, d)
    for i in range(cfg["depth"]):
        b = f"blocks.{i}."
        e.update({
            b + "norm1.weight": (d,), b + "norm1.bias": (d,),
            b + "attn.qkv.weight": (3 * d, d), b + "attn.qkv.bias": (3 * d,),
            b + "attn.proj.weight": (d, d), b + "attn.proj.bias": (d,),
            b + "norm2.weight": (d,), b + "norm2.bias": (d,),
        })
        if cfg["layerscale"]:
            e[b + "ls1.gamma"] = (d,)
            e[b + "ls2.gamma"] = (d,)
        if cfg["ffn_layer"] == "mlp":
            e.update({
                b + "mlp.fc1.weight": (hid, d), b + "mlp.fc1.bias": (hid,),
                b + "mlp.fc2.weight": (d, hid), b + "mlp.fc2.bias": (d,),
            })
        else:
            e.update({
                b + "mlp.w12.weight": (2 * hid, d), b + "mlp.w12.bias": (2 * hid,),
                b + "mlp.w3.weight": (d, hid), b + "mlp.w3.bias": (d,),
            })
    return e


def validate(sd: dict, cfg: dict) -> None:
    want = expected_shapes(cfg)
    problems = []
    for k, shape in want.items():
        if k not in sd:
            problems.append(f"missing tensor '{k}' (expected shape {list(shape)})")
        elif tuple(sd[k].shape) != shape:
            problems.append(f"tensor '{k}': expected shape {list(shape)}, found {list(sd[k].shape)}")
    for k in sd:
        if k not in want:
            problems.append(f"unexpected tensor '{k}' (shape {list(sd[k].shape)})")
    for k, v in sd.items():
        if not v.is_floating_point():
            problems.append(f"tensor '{k}': dtype {v.dtype} is not floating point")
    if problems:
        raise ConvertError("state_dict does not match the inferred configuration "
                           f"{json.dumps(cfg)}:\n  " + "\n  ".join(problems))


# ------------------------------------------------------------------------------ conversion


def convert(src: str, dst: str, dtype: str = "f32", num_heads: int | None = None,
            trust_pickle: bool = False, quiet: bool = False) -> dict:
    if dtype not in DTYPES:
        raise ConvertError(f"--dtype {dtype}: expected one of {list(DTYPES)}")
    raw, layout, hf_config = load_source(src, trust_pickle)
    if layout == "hf":
        sd, notes = hf_to_official(raw)
        if num_heads is None and hf_config and "num_attention_heads" in hf_config:
            num_heads = int(hf_config["num_attention_heads"])
    else:
        sd, notes = official_clean(raw)
    cfg = dc.infer_config(sd, num_heads=num_heads)
    if cfg["embed_dim"] % cfg["num_heads"]:
        raise ConvertError(f"embed_dim {cfg['embed_dim']} not divisible by num_heads {cfg['num_heads']}")
    if hf_config:
        checks = {"hidden_size": cfg["embed_dim"], "num_hidden_layers": cfg["depth"],
                  "patch_size": cfg["patch_size"], "num_register_tokens": cfg["num_register_tokens"]}
        for key, got in checks.items():
            if key in hf_config and int(hf_config[key]) != got:
                raise ConvertError(f"config.json {key} = {hf_config[key]} but the tensors say {got}")
        if bool(hf_config.get("use_swiglu_ffn", False)) != (cfg["ffn_layer"] != "mlp"):
            raise ConvertError(f"config.json use_swiglu_ffn = {hf_config.get('use_swiglu_ffn')} "
                               f"but the tensors say ffn_layer {cfg['ffn_layer']}")
    validate(sd, cfg)
    tdtype = DTYPES[dtype]
    out = {k: v.detach().to(tdtype).contiguous() for k, v in sorted(sd.items())}
    meta_cfg = dict(cfg, dtype=dtype, source_layout=layout, source=os.path.basename(os.path.normpath(src)),
                    interpolate_offset=dc.INTERPOLATE_OFFSET,
                    interpolate_antialias=dc.INTERPOLATE_ANTIALIAS,
                    layer_norm_eps=dc.LAYER_NORM_EPS)
    save_file(out, dst, metadata={"config": json.dumps(meta_cfg, sort_keys=True), "format": "pt"})

    # Reload and compare every tensor with the source after the same cast.
    back = load_file(dst)
    if set(back) != set(out):
        raise ConvertError(f"{dst}: reloaded names differ: {sorted(set(back) ^ set(out))[:8]}")
    for k, v in sd.items():
        want = v.detach().to(tdtype)
        if back[k].dtype != tdtype or back[k].shape != want.shape or not torch.equal(back[k], want):
            raise ConvertError(f"{dst}: tensor '{k}' differs after reload")
    if not quiet:
        for n in notes:
            print(f"note: {n}")
        n_params = sum(v.numel() for v in out.values())
        print(f"{src} ({layout} layout) -> {dst}: {len(out)} tensors, {n_params} parameters, "
              f"{dtype}, {os.path.getsize(dst)} bytes; reload check passed")
        print("config: " + json.dumps(cfg, sort_keys=True))
    return cfg


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("src", help="official .pth, or a Hugging Face directory / model.safetensors / pytorch_model.bin")
    ap.add_argument("dst", help="output .safetensors")
    ap.add_argument("--dtype", choices=sorted(DTYPES), default="f32")
    ap.add_argument("--num-heads", type=int, default=None,
                    help="attention heads (default: config.json, else embed_dim/64 as in all published models)")
    ap.add_argument("--trust-pickle", action="store_true",
                    help="allow torch.load(weights_only=False) for checkpoints holding non-tensor objects")
    args = ap.parse_args()
    try:
        convert(args.src, args.dst, args.dtype, args.num_heads, args.trust_pickle)
    except (ConvertError, KeyError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
