"""Polar-aware Cross Attention (PCA): ring masks split a feature map by radius, patch tokens of the
masked copies attend from one sub-task's features to the other's.

Tensor names match the release (``to_patch_embedding.{1,2,3}``, ``pos_embedding``, ``cls_token``,
``attention.to_q/to_kv/to_out.0``, ``linear``). Token layout: ``b c (h p1) (w p2) -> b (h w) (p1 p2 c)``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from model.config import PcaConfig

# Ring boundaries as fractions of the map's half side, per mask count (OFFICIAL.md: on the 128 map
# 2 masks split at r=32; 4 at 32/48/64; 8 at 16, 24, ..., 64). The last region is the blind corners.
RING_FRACTIONS: dict[int, tuple[float, ...]] = {
    1: (),
    2: (0.5,),
    4: (0.5, 0.75, 1.0),
    8: (0.25, 0.375, 0.5, 0.625, 0.75, 0.875, 1.0),
}


def _polar_rings_cpu(num_masks: int, height: int, width: int) -> Tensor:
    try:
        fractions = RING_FRACTIONS[num_masks]
    except KeyError:
        raise ValueError(f"num_masks must be one of {sorted(RING_FRACTIONS)}, got {num_masks}") from None
    cy, cx = height // 2, width // 2
    ys = torch.arange(height, dtype=torch.float32)[:, None] - cy
    xs = torch.arange(width, dtype=torch.float32)[None, :] - cx
    dist2 = ys**2 + xs**2
    half = min(height, width) / 2
    # Filled circles (dist <= r) as a rasteriser draws them; each ring is a difference of two discs.
    discs = [dist2 <= (f * half) ** 2 for f in fractions]
    masks, inner = [], torch.zeros(height, width, dtype=torch.bool)
    for disc in discs:
        masks.append(disc & ~inner)
        inner = inner | disc
    masks.append(~inner)
    # Outermost first, as the release concatenates them: its PCA and conv6/conv7 weights expect this layout.
    return torch.stack(masks[::-1]).float()


def polar_rings(
    num_masks: int, height: int, width: int, device: torch.device | None = None, dtype: torch.dtype = torch.float32
) -> Tensor:
    """``[num_masks, H, W]`` binary masks centred on the map, outermost first: the outside (blind corners),
    the rings from the outer one inwards, and the inner disc last (the release's channel order)."""
    return _polar_rings_cpu(num_masks, height, width).to(device=device, dtype=dtype)


def mask_major_token_index(num_masks: int, channels: int, patch_size: int, mask_order: list[int]) -> Tensor:
    """Index over a PCA token (``p1 p2 (m c)``) that reorders its masked copies: ``token[..., index]`` puts
    mask ``mask_order[k]`` in slot k. Used to re-lay out stored weights, e.g. ``reorder_pca_masks``."""
    if sorted(mask_order) != list(range(num_masks)):
        raise ValueError(f"mask_order must be a permutation of 0..{num_masks - 1}, got {mask_order}")
    per_pixel = torch.cat([torch.arange(channels) + m * channels for m in mask_order])
    pixels = torch.arange(patch_size * patch_size)[:, None] * (num_masks * channels)
    return (pixels + per_pixel[None, :]).reshape(-1)


def reorder_pca_masks(
    state: dict[str, Tensor], num_masks: int, channels: int, patch_size: int, mask_order: list[int]
) -> dict[str, Tensor]:
    """A copy of ``state`` whose PCA token embeddings (LayerNorm and Linear over the masked copies) read
    the masks in ``mask_order``: the same model for inputs whose masks are permuted that way. The PCA
    output (``linear``) and ``conv6``/``conv7`` see a learned layout, not the masks, and stay as they are."""
    index = mask_major_token_index(num_masks, channels, patch_size, mask_order)
    out = dict(state)
    for name, tensor in state.items():
        if ".to_patch_embedding.1." in name:  # LayerNorm(token_dim) weight and bias
            out[name] = tensor[index].clone()
        elif name.endswith(".to_patch_embedding.2.weight"):  # Linear(token_dim -> dim): its input columns
            out[name] = tensor[:, index].clone()
    return out


class CrossAttention(nn.Module):
    def __init__(self, dim: int, heads: int, dim_head: int) -> None:
        super().__init__()
        inner = heads * dim_head
        self.heads = heads
        self.scale = dim_head**-0.5
        self.to_q = nn.Linear(dim, inner, bias=False)
        self.to_kv = nn.Linear(dim, inner * 2, bias=False)
        self.to_out = nn.Sequential(nn.Linear(inner, dim), nn.Dropout(0.0))

    def forward(self, x: Tensor, y: Tensor) -> Tensor:
        b, n, _ = x.shape
        q = self.to_q(x)
        k, v = self.to_kv(y).chunk(2, dim=-1)
        q, k, v = (t.view(b, -1, self.heads, t.shape[-1] // self.heads).transpose(1, 2) for t in (q, k, v))
        attn = (q @ k.transpose(-2, -1)) * self.scale
        out = (attn.softmax(dim=-1) @ v).transpose(1, 2).reshape(b, n, -1)
        return self.to_out(out)


class PolarCrossAttention(nn.Module):
    """Query features X attend to key/value features Y, both ``[B, C, H, W]``; returns ``[B, M*C, H, W]``."""

    def __init__(self, channels: int, config: PcaConfig, native_grid: int) -> None:
        super().__init__()
        self.config = config
        self.native_grid = native_grid
        token_dim = channels * config.num_masks * config.patch_size**2
        self.to_patch_embedding = nn.Sequential(
            nn.Identity(),  # index 0 is the release's (parameter-free) Rearrange
            nn.LayerNorm(token_dim),
            nn.Linear(token_dim, config.dim),
            nn.LayerNorm(config.dim),
        )
        self.pos_embedding = nn.Parameter(torch.randn(1, native_grid**2 + 1, config.dim))
        self.cls_token = nn.Parameter(torch.randn(1, 1, config.dim))  # kept for checkpoint parity; unused
        self.attention = CrossAttention(config.dim, config.heads, config.dim_head)
        self.linear = nn.Linear(config.dim, token_dim)

    def _tokens(self, x: Tensor, rings: Tensor) -> Tensor:
        b, _, h, w = x.shape
        p = self.config.patch_size
        masked = (x.unsqueeze(1) * rings.unsqueeze(1)).reshape(b, -1, h, w)  # [B, M*C, H, W], mask-major
        tokens = masked.view(b, -1, h // p, p, w // p, p).permute(0, 2, 4, 3, 5, 1)
        return tokens.reshape(b, (h // p) * (w // p), -1)

    def _positions(self, grid_h: int, grid_w: int) -> Tensor:
        pos = self.pos_embedding[:, : self.native_grid**2]
        if (grid_h, grid_w) == (self.native_grid, self.native_grid):
            return pos
        # Other input sizes: resample the learned grid (as timm does for ViT position embeddings).
        grid = pos.reshape(1, self.native_grid, self.native_grid, -1).permute(0, 3, 1, 2)
        grid = F.interpolate(grid, size=(grid_h, grid_w), mode="bicubic", align_corners=False)
        return grid.permute(0, 2, 3, 1).reshape(1, grid_h * grid_w, -1)

    def forward(self, x: Tensor, y: Tensor) -> Tensor:
        b, _, h, w = x.shape
        p = self.config.patch_size
        if h % p or w % p:
            raise ValueError(f"PCA needs a feature map divisible by the patch size {p}, got {h}x{w}")
        rings = polar_rings(self.config.num_masks, h, w, x.device, x.dtype)
        pos = self._positions(h // p, w // p)
        qx = self.to_patch_embedding(self._tokens(x, rings)) + pos
        ky = self.to_patch_embedding(self._tokens(y, rings)) + pos
        out = self.linear(self.attention(qx, ky))
        out = out.view(b, h // p, w // p, p, p, -1).permute(0, 5, 1, 3, 2, 4)
        return out.reshape(b, -1, h, w)

    # The same function in convolutions (the exported expression): no 6-D token transposes, no
    # [B, M*C, H, W] output. Weights are derived from the parameters in the graph (constant-folded
    # at export), so checkpoints are unchanged.

    def _embed_as_conv(self, x: Tensor, rings: Tensor) -> Tensor:
        """``to_patch_embedding(_tokens(x, rings))``: LayerNorm + Linear over a patch = a stride-p conv."""
        p = self.config.patch_size
        norm, linear = self.to_patch_embedding[1], self.to_patch_embedding[2]
        dim, token_dim = linear.out_features, linear.in_features  # ints, not traced shapes: static kernels
        # mask-major copies as 4-D products and a concat: a 5-D broadcast costs runtimes two layout reorders
        masked = torch.cat([x * rings[k : k + 1] for k in range(self.config.num_masks)], dim=1)
        # token feature k = (row * p + col) * M*C + mask-major channel: the Linear's columns as a p x p kernel
        kernel = (linear.weight * norm.weight).view(dim, p, p, token_dim // (p * p)).permute(0, 3, 1, 2)
        w_gamma = (linear.weight * norm.weight).sum(1).view(1, dim, 1, 1)
        w_beta = (linear.weight @ norm.bias + linear.bias).view(1, dim, 1, 1)
        # the rings partition the map, so a token's sum and sum of squares are those of x over its patch
        mean = F.avg_pool2d(x.sum(1, keepdim=True), p) * (p * p / token_dim)
        mean_sq = F.avg_pool2d((x * x).sum(1, keepdim=True), p) * (p * p / token_dim)
        rstd = torch.rsqrt(mean_sq - mean * mean + norm.eps)
        embedded = rstd * (F.conv2d(masked, kernel, stride=p) - mean * w_gamma) + w_beta
        return self.to_patch_embedding[3](embedded.flatten(2).transpose(1, 2))

    def forward_into(self, x: Tensor, y: Tensor, out_conv: nn.Conv2d, bias_channel: bool = False) -> Tensor:
        """``out_conv(self(x, y))`` for a 1x1 ``out_conv``: the output Linear, un-patching and out_conv fold
        into one stride-p transposed conv plus a constant per-position bias.

        ``bias_channel``: the bias as the kernel of one more, constant-1 input channel (the kernel tiles the
        output exactly, stride = size), so no full-size constant is added: a CPU runtime then keeps the sum
        with the painting in its blocked layout instead of reordering both to planar for it."""
        b, _, h, w = x.shape
        p = self.config.patch_size
        if h % p or w % p:
            raise ValueError(f"PCA needs a feature map divisible by the patch size {p}, got {h}x{w}")
        rings = polar_rings(self.config.num_masks, h, w, x.device, x.dtype)
        pos = self._positions(h // p, w // p)
        attended = self.attention(self._embed_as_conv(x, rings) + pos, self._embed_as_conv(y, rings) + pos)
        token_dim, dim = self.linear.out_features, self.linear.in_features
        mc = token_dim // (p * p)
        mix = out_conv.weight.view(out_conv.out_channels, mc)
        # Linear row (row * p + col) * M*C + channel -> a [dim, M*C, p, p] un-patching kernel, then mixed
        kernel = torch.einsum("rcmd,om->dorc", self.linear.weight.view(p, p, mc, dim), mix)
        bias = torch.einsum("rcm,om->orc", self.linear.bias.view(p, p, mc), mix)
        bias = bias + out_conv.bias.view(-1, 1, 1) if out_conv.bias is not None else bias
        grid = attended.transpose(1, 2).reshape(b, dim, h // p, w // p)
        if bias_channel:
            ones = torch.ones_like(grid[:, :1])
            return F.conv_transpose2d(torch.cat([grid, ones], 1), torch.cat([kernel, bias[None]], 0), stride=p)
        return F.conv_transpose2d(grid, kernel, stride=p) + bias.repeat(1, h // p, w // p)


def native_pca_grid(img_size: int, patch_size: int) -> int:
    """Token grid side at the config's native input size (PCA runs on the stride-4 map)."""
    side = img_size // 4
    if side % patch_size:
        raise ValueError(f"img_size/4 = {side} is not divisible by the PCA patch size {patch_size}")
    return side // patch_size
