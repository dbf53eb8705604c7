"""Shared helpers for the DINOv2 weight tools.

Everything that needs the architecture imports it from the *official* `dinov2` package
(facebookresearch/dinov2); nothing here re-implements the model except the independent
float64 reference in `reference_forward_f64`, which exists only to check that the official
f32 outputs written into fixtures are well conditioned.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import inspect
import math
import os
import warnings
from functools import partial

# The official code prints a warning per layer file when xFormers is absent; it then falls
# back to plain PyTorch attention (scaled_dot_product_attention), which is what we want on CPU.
warnings.filterwarnings("ignore", message="xFormers is")

import torch  # noqa: E402

# Architecture constants of the official code (dinov2/models/vision_transformer.py, layers/).
PATCH_SIZE = 14  # every published DINOv2 backbone is /14
LAYER_NORM_EPS = 1e-6  # partial(nn.LayerNorm, eps=1e-6) in DinoVisionTransformer
INTERPOLATE_OFFSET = 0.1  # DinoVisionTransformer default and dinov2/hub/backbones.py
INTERPOLATE_ANTIALIAS = False  # idem
HUB_LAYERSCALE_INIT = 1.0  # init_values the hub uses when it builds the published models
OFFICIAL_DINOV2_COMMIT = "b8931f7bf91576930313be2c6d6af376033b35f0"  # the snapshot we used

# Published configurations (dinov2/models/vision_transformer.py vit_* and hub/backbones.py).
ARCHS = {
    "vits14": dict(arch="vit_small", embed_dim=384, depth=12, num_heads=6, ffn_layer="mlp"),
    "vitb14": dict(arch="vit_base", embed_dim=768, depth=12, num_heads=12, ffn_layer="mlp"),
    "vitl14": dict(arch="vit_large", embed_dim=1024, depth=24, num_heads=16, ffn_layer="mlp"),
    "vitg14": dict(arch="vit_giant2", embed_dim=1536, depth=40, num_heads=24, ffn_layer="swiglufused"),
}
# Every published model has head_dim 64 (384/6, 768/12, 1024/16, 1536/24).
PUBLISHED_HEAD_DIM = 64


def import_official():
    """Imports the official dinov2 model and layer modules, failing with a clear message if
    the installed package predates register tokens (PyPI 'dinov2 0.0.1.dev2' does)."""
    try:
        from dinov2.models import vision_transformer as vits
        from dinov2.layers import block as block_mod
        from dinov2.layers import attention as attn_mod
    except ImportError as e:  # pragma: no cover - environment problem
        raise SystemExit(
            f"cannot import the official dinov2 package ({e}); see weights-tools/README.md"
        )
    params = inspect.signature(vits.DinoVisionTransformer).parameters
    for needed in ("num_register_tokens", "interpolate_offset", "interpolate_antialias"):
        if needed not in params:
            raise SystemExit(
                f"installed dinov2 ({vits.__file__}) has no '{needed}' argument: it predates "
                "register tokens. Install facebookresearch/dinov2 from GitHub "
                f"(commit {OFFICIAL_DINOV2_COMMIT}) with pip --no-deps; see weights-tools/README.md"
            )
    return vits, block_mod, attn_mod


def dinov2_provenance() -> dict:
    """Version of the official package and a fingerprint of the source files that define the
    architecture, so a fixture says exactly which code produced it."""
    vits, block_mod, _ = import_official()
    pkg_dir = os.path.dirname(os.path.dirname(vits.__file__))
    h = hashlib.sha256()
    files = ["models/vision_transformer.py"] + [
        f"layers/{n}"
        for n in sorted(os.listdir(os.path.join(pkg_dir, "layers")))
        if n.endswith(".py")
    ]
    for rel in files:
        with open(os.path.join(pkg_dir, rel), "rb") as f:
            h.update(rel.encode() + b"\0" + f.read())
    try:
        version = importlib.metadata.version("dinov2")
    except importlib.metadata.PackageNotFoundError:
        version = "unknown"
    return {
        "dinov2_version": version,
        "dinov2_source_sha256": h.hexdigest(),
        "dinov2_expected_commit": OFFICIAL_DINOV2_COMMIT,
    }


def build_official(
    embed_dim: int,
    depth: int,
    num_heads: int,
    img_size: int,
    num_register_tokens: int = 0,
    mlp_ratio: float = 4.0,
    ffn_layer: str = "mlp",
    init_values: float = HUB_LAYERSCALE_INIT,
    patch_size: int = PATCH_SIZE,
):
    """The official DinoVisionTransformer exactly as dinov2/hub/backbones.py builds the
    published models (block_chunks=0 so tensors are named blocks.{i}.*, MemEffAttention blocks
    like vit_small/base/large/giant2, offset 0.1, no antialias), in eval mode."""
    vits, block_mod, attn_mod = import_official()
    model = vits.DinoVisionTransformer(
        img_size=img_size,
        patch_size=patch_size,
        embed_dim=embed_dim,
        depth=depth,
        num_heads=num_heads,
        mlp_ratio=mlp_ratio,
        block_fn=partial(block_mod.NestedTensorBlock, attn_class=attn_mod.MemEffAttention),
        ffn_layer=ffn_layer,
        init_values=init_values,
        block_chunks=0,
        num_register_tokens=num_register_tokens,
        interpolate_offset=INTERPOLATE_OFFSET,
        interpolate_antialias=INTERPOLATE_ANTIALIAS,
    )
    return model.eval()


def build_published(name: str, num_register_tokens: int = 0, img_size: int = 518):
    """A published configuration ('vits14', 'vitl14', ...) with its default random init."""
    a = ARCHS[name]
    return build_official(
        embed_dim=a["embed_dim"],
        depth=a["depth"],
        num_heads=a["num_heads"],
        img_size=img_size,
        num_register_tokens=num_register_tokens,
        ffn_layer=a["ffn_layer"],
    )


def infer_config(sd: dict, num_heads: int | None = None) -> dict:
    """Configuration of a state_dict in the official names, inferred from tensor shapes only.

    num_heads is not recoverable from shapes; unless given it is embed_dim / 64, which holds for
    every published model (PUBLISHED_HEAD_DIM)."""
    def shape(k):
        return tuple(sd[k].shape)

    for k in ("patch_embed.proj.weight", "pos_embed", "cls_token", "norm.weight"):
        if k not in sd:
            raise KeyError(f"missing tensor '{k}' (not an official DINOv2 state_dict?)")
    d, cin, ph, pw = shape("patch_embed.proj.weight")
    if ph != pw:
        raise ValueError(f"patch_embed.proj.weight: non-square patch {ph}x{pw}")
    n_pos = shape("pos_embed")[1] - 1
    m = int(round(math.sqrt(n_pos)))
    if m * m != n_pos:
        raise ValueError(f"pos_embed: {n_pos} patch positions is not a square grid")
    depth = 0
    while f"blocks.{depth}.norm1.weight" in sd:
        depth += 1
    if depth == 0:
        raise KeyError("no 'blocks.0.norm1.weight': no transformer blocks found")
    if "blocks.0.mlp.fc1.weight" in sd:
        ffn_layer = "mlp"
        hidden = shape("blocks.0.mlp.fc1.weight")[0]
        mlp_ratio = hidden / d
    elif "blocks.0.mlp.w12.weight" in sd:
        ffn_layer = "swiglufused"
        hidden = shape("blocks.0.mlp.w12.weight")[0] // 2
        # SwiGLUFFNFused turns the nominal hidden width h into (int(h*2/3)+7)//8*8; the
        # published models use mlp_ratio 4, which is the only ratio we can report.
        mlp_ratio = 4.0
        if (int(4 * d * 2 / 3) + 7) // 8 * 8 != hidden:
            raise ValueError(f"blocks.0.mlp.w12.weight: hidden {hidden} is not SwiGLU of 4*{d}")
    else:
        raise KeyError("blocks.0.mlp has neither fc1 (MLP) nor w12 (SwiGLU) weights")
    num_reg = shape("register_tokens")[1] if "register_tokens" in sd else 0
    if num_heads is None:
        if d % PUBLISHED_HEAD_DIM:
            raise ValueError(f"embed_dim {d} is not a multiple of 64; give num_heads explicitly")
        num_heads = d // PUBLISHED_HEAD_DIM
    return {
        "embed_dim": d,
        "depth": depth,
        "num_heads": num_heads,
        "patch_size": ph,
        "in_chans": cin,
        "pos_embed_grid": m,
        "img_size": m * ph,
        "num_register_tokens": num_reg,
        "mlp_ratio": mlp_ratio,
        "ffn_hidden": hidden,
        "ffn_layer": ffn_layer,
        "layerscale": "blocks.0.ls1.gamma" in sd,
        "has_mask_token": "mask_token" in sd,
    }


# ---------------------------------------------------------------------------------------------
# Independent float64 reference (used only as a conditioning check of the f32 fixtures).


def _cubic_weights(t: float, a: float = -0.75):
    """Keys cubic convolution weights for the 4 taps at offsets -1, 0, 1, 2 (PyTorch's A)."""
    def near(x):  # |x| <= 1
        return ((a + 2) * x - (a + 3)) * x * x + 1

    def far(x):  # 1 < |x| < 2
        return ((a * x - 5 * a) * x + 8 * a) * x - 4 * a

    return [far(t + 1), near(t), near(1 - t), far(2 - t)]


def bicubic_pos_embed_f64(pos_embed: torch.Tensor, gh: int, gw: int, offset: float = INTERPOLATE_OFFSET):
    """Resamples the [1, 1+M*M, D] positional embedding to a gh x gw grid the way the official
    interpolate_pos_encoding does: F.interpolate(mode='bicubic', align_corners=False,
    antialias=False, scale_factor=((gh+offset)/M, (gw+offset)/M)). With a scale factor given,
    PyTorch maps output index o to source s = (o + 0.5) / scale - 0.5 (NOT (o+0.5)*M/gh - 0.5),
    takes taps floor(s)-1..floor(s)+2 clamped to the border, A = -0.75. Skipped (returned
    unchanged) when the grid already matches, as the official code does when npatch == N and
    the input is square."""
    pe = pos_embed.detach().double()[0]
    n = pe.shape[0] - 1
    m = int(round(math.sqrt(n)))
    if gh * gw == n and gh == gw:
        return pe
    grid = pe[1:].reshape(m, m, -1)

    def axis_matrix(out_n, scale):
        w = torch.zeros(out_n, m, dtype=torch.float64)
        for o in range(out_n):
            s = (o + 0.5) / scale - 0.5
            i0 = math.floor(s)
            for k, c in enumerate(_cubic_weights(s - i0)):
                w[o, min(max(i0 - 1 + k, 0), m - 1)] += c
        return w

    wy = axis_matrix(gh, (gh + offset) / m)
    wx = axis_matrix(gw, (gw + offset) / m)
    out = torch.einsum("ym,mnd,xn->yxd", wy, grid, wx).reshape(gh * gw, -1)
    return torch.cat([pe[:1], out], 0)


def reference_forward_f64(sd: dict, cfg: dict, x: torch.Tensor):
    """Float64 forward written from the architecture description (not the official code):
    returns (block outputs list, final normed tokens). Used to measure how far the official f32
    result is from exact arithmetic, i.e. which parity bound a correct port can meet."""
    import torch.nn.functional as F

    t = {k: v.detach().double() for k, v in sd.items()}
    x = x.double()
    b, _, h, w = x.shape
    p, d, r = cfg["patch_size"], cfg["embed_dim"], cfg["num_register_tokens"]
    gh, gw = h // p, w // p
    tok = F.conv2d(x, t["patch_embed.proj.weight"], t["patch_embed.proj.bias"], stride=p)
    tok = tok.flatten(2).transpose(1, 2)
    tok = torch.cat([t["cls_token"].expand(b, -1, -1), tok], 1)
    tok = tok + bicubic_pos_embed_f64(sd["pos_embed"], gh, gw).unsqueeze(0)
    if r:
        tok = torch.cat([tok[:, :1], t["register_tokens"].expand(b, -1, -1), tok[:, 1:]], 1)
    heads = cfg["num_heads"]
    hd = d // heads
    blocks = []
    for i in range(cfg["depth"]):
        pre = f"blocks.{i}."
        y = F.layer_norm(tok, (d,), t[pre + "norm1.weight"], t[pre + "norm1.bias"], LAYER_NORM_EPS)
        qkv = F.linear(y, t[pre + "attn.qkv.weight"], t[pre + "attn.qkv.bias"])
        q, k, v = qkv.reshape(b, -1, 3, heads, hd).permute(2, 0, 3, 1, 4)
        att = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(hd), -1)
        y = (att @ v).transpose(1, 2).reshape(b, -1, d)
        y = F.linear(y, t[pre + "attn.proj.weight"], t[pre + "attn.proj.bias"])
        tok = tok + (y * t[pre + "ls1.gamma"] if pre + "ls1.gamma" in t else y)
        y = F.layer_norm(tok, (d,), t[pre + "norm2.weight"], t[pre + "norm2.bias"], LAYER_NORM_EPS)
        if cfg["ffn_layer"] == "mlp":
            y = F.gelu(F.linear(y, t[pre + "mlp.fc1.weight"], t[pre + "mlp.fc1.bias"]))  # erf GELU
            y = F.linear(y, t[pre + "mlp.fc2.weight"], t[pre + "mlp.fc2.bias"])
        else:
            y12 = F.linear(y, t[pre + "mlp.w12.weight"], t[pre + "mlp.w12.bias"])
            y1, y2 = y12.chunk(2, -1)
            y = F.linear(F.silu(y1) * y2, t[pre + "mlp.w3.weight"], t[pre + "mlp.w3.bias"])
        tok = tok + (y * t[pre + "ls2.gamma"] if pre + "ls2.gamma" in t else y)
        blocks.append(tok)
    normed = F.layer_norm(tok, (d,), t["norm.weight"], t["norm.bias"], LAYER_NORM_EPS)
    return blocks, normed


GEM_P = 4.0  # SCC-Loc (docs/architecture.md §7): GeM exponent for the retrieval descriptor
GEM_EPS = 1e-6  # clamp minimum before the power


def gem_l2(patch_tokens: torch.Tensor, p: float = GEM_P, eps: float = GEM_EPS) -> torch.Tensor:
    """[B, N, D] -> [B, D]: (mean_n clamp(x, eps)^p)^(1/p), then L2-normalised over D.
    Computed in float64 and returned in float64."""
    x = patch_tokens.double().clamp(min=eps).pow(p).mean(1).pow(1.0 / p)
    return x / x.norm(dim=-1, keepdim=True)


def l2n(x: torch.Tensor) -> torch.Tensor:
    x = x.double()
    return x / x.norm(dim=-1, keepdim=True)
