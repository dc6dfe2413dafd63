"""The architecture: release-compatible tensor layout, every size a multiple of 32, ablations, PCA geometry."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from model.official import read_manifest
from model.pca import PolarCrossAttention, polar_rings
from model.registry import create_model, get_config, list_variants
from model.uper_head import adaptive_avg_pool

RELEASE_PARAMETERS = 280_107_105  # the manifest's total (shared/reference/README.md)


def tiny(variant: str = "fishdreamer-compact", **changes: object) -> torch.nn.Module:
    torch.manual_seed(0)
    return create_model(get_config(variant, **changes)).eval()


def test_release_variant_matches_manifest_one_to_one() -> None:
    model = create_model("fishdreamer-s")
    state = model.state_dict()
    manifest = read_manifest()
    assert len(manifest) == 472
    for entry in manifest:
        assert entry.key in state, entry.key
        assert tuple(state[entry.key].shape) == entry.shape, entry.key
        assert state[entry.key].dtype == entry.dtype, entry.key
    extras = sorted(set(state) - {e.key for e in manifest})
    # The only tensors the release lacks are the four PPM conv units (OFFICIAL.md, Quirks).
    assert extras and all(k.startswith("bi_decoder.psp_modules.") for k in extras)
    assert len(extras) == 4 * 6
    ppm = sum(state[k].numel() for k in extras if not k.endswith(("running_mean", "running_var", "tracked")))
    assert sum(p.numel() for p in model.parameters()) == RELEASE_PARAMETERS + ppm


@pytest.mark.parametrize("size", [64, 96, 160])
def test_compact_forward_any_multiple_of_32(size: int) -> None:
    model = tiny(img_size=128)
    with torch.inference_mode():
        image, logits = model(torch.rand(2, 3, size, size))
    assert image.shape == (2, 3, size, size)
    assert logits.shape == (2, 20, size, size)
    assert torch.isfinite(image).all() and torch.isfinite(logits).all()


def test_sizes_not_multiple_of_32_are_refused() -> None:
    with pytest.raises(ValueError, match="multiples of 32"):
        tiny()(torch.rand(1, 3, 100, 100))


def test_window_7_pads_feature_maps_like_the_release() -> None:
    # Release geometry (window 7, Swin-S head widths shrunk): 224/4 = 56 tiles, 256/4 = 64 needs padding.
    config = get_config("fishdreamer-s", img_size=256).replace(
        swin=get_config("fishdreamer-s").swin.__class__(embed_dim=24, depths=(2, 2, 2, 2), num_heads=(1, 2, 3, 6)),
        head_channels=16,
        outpaint_channels=(32, 16, 16, 8),
    )
    torch.manual_seed(0)
    model = create_model(config).eval()
    for size in (224, 256):
        with torch.inference_mode():
            image, logits = model(torch.rand(1, 3, size, size))
        assert image.shape[-1] == size and logits.shape[-1] == size


def test_each_sample_of_a_batch_is_independent() -> None:
    model = tiny(img_size=128)
    x = torch.rand(3, 3, 128, 128)
    with torch.inference_mode():
        batch_image, batch_logits = model(x)
        one_image, one_logits = model(x[1:2])
    torch.testing.assert_close(batch_image[1:2], one_image, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(batch_logits[1:2], one_logits, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("suffix", ["masks2", "masks8", "s2p", "p2s", "nomask"])
def test_paper_ablations_are_registered_and_run(suffix: str) -> None:
    name = f"fishdreamer-compact-{suffix}"
    assert name in list_variants() and f"fishdreamer-s-{suffix}" in list_variants()
    model = tiny(name, img_size=64)
    keys = model.state_dict().keys()
    fusion = model.config.pca.fusion
    assert any(k.startswith("bi_decoder.atten1.") for k in keys) == (fusion in ("bi", "p2s"))
    assert any(k.startswith("bi_decoder.atten2.") for k in keys) == (fusion in ("bi", "s2p"))
    with torch.inference_mode():
        image, logits = model(torch.rand(1, 3, 64, 64))
    assert image.shape == (1, 3, 64, 64) and logits.shape == (1, 20, 64, 64)


def test_mask_count_scales_pca_channels() -> None:
    for masks, name in ((2, "masks2"), (4, None), (8, "masks8")):
        model = tiny(f"fishdreamer-s-{name}" if name else "fishdreamer-s", img_size=512)
        weight = model.state_dict()["bi_decoder.conv6.weight"]
        assert weight.shape == (384, masks * 384, 1, 1)


def test_polar_rings_partition_the_map_at_the_release_radii_outermost_first() -> None:
    # OFFICIAL.md / the golden fixture: outside r=64, ring 48-64, ring 32-48, inner disc r<=32, in that order.
    rings = polar_rings(4, 128, 128)
    assert rings.shape == (4, 128, 128)
    assert torch.equal(rings.sum(0), torch.ones(128, 128))  # every cell in exactly one region
    assert rings.sum((1, 2)).tolist() == [3533, 5638, 4004, 3209]  # the release's cv2-drawn pixel counts
    ys, xs = torch.meshgrid(torch.arange(128.0), torch.arange(128.0), indexing="ij")
    dist = ((ys - 64) ** 2 + (xs - 64) ** 2).sqrt()
    assert rings[0][dist > 64.5].all() and not rings[0][dist < 63.5].any()  # the blind corners
    assert rings[2][(dist > 32.5) & (dist < 47.5)].all()
    assert rings[3][dist <= 31.5].all() and not rings[3][dist > 32.5].any()  # the inner disc, last
    for n in (2, 8):
        rings = polar_rings(n, 64, 64)
        assert torch.equal(rings.sum(0), torch.ones(64, 64))
        assert rings[0, 0, 0] == 1 and rings[-1, 32, 32] == 1  # corner in the first mask, centre in the last
        dist64 = ((ys[:64, :64] - 32) ** 2 + (xs[:64, :64] - 32) ** 2).sqrt()
        radius = [dist64[m.bool()].max() for m in rings]  # each region's outer edge lies inside the previous
        assert radius == sorted(radius, reverse=True)
    assert polar_rings(1, 32, 32).sum() == 32 * 32


def test_pca_tokens_use_the_release_layout() -> None:
    # b c (h p1) (w p2) -> b (h w) (p1 p2 c), with the masked copies concatenated mask-major along c.
    pca = PolarCrossAttention(
        channels=3,
        config=get_config("fishdreamer-compact").pca.__class__(num_masks=2, patch_size=2, dim=4, heads=1, dim_head=4),
        native_grid=2,
    )
    x = torch.arange(1 * 3 * 4 * 4, dtype=torch.float32).view(1, 3, 4, 4)
    rings = polar_rings(2, 4, 4)
    tokens = pca._tokens(x, rings)
    masked = torch.cat([x * rings[0], x * rings[1]], dim=1)  # [1, 6, 4, 4]: outside first, then the disc
    expected = masked.view(1, 6, 2, 2, 2, 2).permute(0, 2, 4, 3, 5, 1).reshape(1, 4, 24)
    assert torch.equal(tokens, expected)
    assert tokens[0, 1, :6].tolist() == masked[0, :, 0, 2].tolist()  # token (0,1), pixel (0,0) of its patch


def test_pca_follows_the_feature_map_size() -> None:
    pca = tiny(img_size=128).bi_decoder.atten1
    for side in (32, 48, 64):
        out = pca(torch.rand(1, 32, side, side), torch.rand(1, 32, side, side))
        assert out.shape == (1, 4 * 32, side, side)


@pytest.mark.parametrize("bins", [1, 2, 3, 6])
def test_adaptive_pool_matches_pytorch(bins: int) -> None:
    x = torch.randn(2, 5, 16, 13)
    torch.testing.assert_close(adaptive_avg_pool(x, bins), F.adaptive_avg_pool2d(x, bins), atol=1e-6, rtol=1e-6)


def test_release_ppm_pools_nothing_paper_ppm_pools() -> None:
    release = tiny("fishdreamer-s", img_size=64).bi_decoder.psp_modules
    paper = tiny("fishdreamer-s-paper", img_size=64).bi_decoder.psp_modules
    paper.load_state_dict(release.state_dict())
    x = torch.randn(1, 768, 4, 4)
    with torch.inference_mode():
        r, p = release(x), paper(x)
    assert r.shape == p.shape == (1, 768 + 4 * 384, 4, 4)
    assert not torch.allclose(r, p)
    # Paper mode at scale 1 is constant over the map; the release's unpooled branch is not.
    scale1 = p[:, 768 : 768 + 384]
    assert torch.allclose(scale1, scale1[..., :1, :1].expand_as(scale1))


def test_release_variant_runs_at_its_native_512() -> None:
    # The released weights only work at 512x512 (PCA built for the 128x128 stride-4 map).
    torch.manual_seed(0)
    model = create_model("fishdreamer-s").eval()
    with torch.inference_mode():
        image, logits = model(torch.rand(1, 3, 512, 512))
    assert image.shape == (1, 3, 512, 512) and logits.shape == (1, 20, 512, 512)
    assert model.bi_decoder.atten1.pos_embedding.shape == (1, 257, 512)
