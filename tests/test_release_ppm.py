"""The release PPM's BatchNorm: each image's own statistics (the release at batch 1), whatever the batch."""

from __future__ import annotations

import torch
from torch import nn

from model.official import seed_release_ppm
from model.registry import create_model, get_config
from model.uper_head import PerImageBatchNorm


def test_release_ppm_output_of_a_frame_is_the_same_alone_or_in_a_batch_of_8() -> None:
    torch.manual_seed(0)
    model = create_model(get_config("fishdreamer-s", img_size=64)).eval()
    seed_release_ppm(model)
    assert all(isinstance(stage.bn, PerImageBatchNorm) for stage in model.bi_decoder.psp_modules)
    frames = torch.rand(8, 3, 64, 64)
    with torch.inference_mode():
        batch_image, batch_logits = model(frames)
        for i in (0, 5):
            image, logits = model(frames[i : i + 1])
            torch.testing.assert_close(batch_image[i : i + 1], image, atol=1e-5, rtol=0)
            torch.testing.assert_close(batch_logits[i : i + 1], logits, atol=1e-5, rtol=0)


def test_per_image_norm_is_the_releases_batch_statistics_at_batch_1_and_does_not_mix_a_batch() -> None:
    torch.manual_seed(1)
    ours = PerImageBatchNorm(16).eval()
    nn.init.normal_(ours.weight)
    nn.init.normal_(ours.bias)
    ours.running_mean.fill_(3.0)  # never used: a running-stat BatchNorm would shift every output by it
    release = nn.BatchNorm2d(16).train()  # the release's PPM BatchNorm is always in training mode
    release.load_state_dict(ours.state_dict())
    frames = torch.randn(8, 16, 16, 16) * torch.linspace(0.5, 4.0, 8)[:, None, None, None]
    with torch.no_grad():
        for i in range(8):
            torch.testing.assert_close(ours(frames[i : i + 1]), release(frames[i : i + 1]), atol=1e-5, rtol=1e-5)
        mixed = release(frames)  # the release at batch 8: statistics pooled over all eight frames
        alone = ours(frames)
    torch.testing.assert_close(alone[2:3], ours(frames[2:3]), atol=1e-6, rtol=0)
    assert (mixed[2] - alone[2]).abs().max() > 0.1
    assert torch.equal(ours.running_mean, torch.full((16,), 3.0))  # not updated


def test_paper_ppm_keeps_running_statistics() -> None:
    paper = create_model(get_config("fishdreamer-compact", img_size=64)).bi_decoder.psp_modules
    release = create_model(get_config("fishdreamer-compact", img_size=64, ppm_mode="release")).bi_decoder.psp_modules
    assert all(type(stage.bn) is nn.BatchNorm2d for stage in paper)
    assert all(isinstance(stage.bn, PerImageBatchNorm) for stage in release)
    assert paper.state_dict().keys() == release.state_dict().keys()  # the same checkpoint layout
