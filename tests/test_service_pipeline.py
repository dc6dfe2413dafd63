"""The request stages alone, and the batched pipeline agreeing with the in-process path."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from model.errors import FovError, ImageError
from service.core.batcher import Batcher
from service.core.pipeline import (
    CompletionPipeline,
    CompletionRequest,
    OutputOptions,
    checked_fov_circle,
    complete_now,
    decode_stage,
)
from tests.service_support import decode_png, fisheye_frame, fisheye_png, load_predictor, png_bytes


@pytest.fixture(scope="module")
def predictor(compact_weights):
    return load_predictor(compact_weights)


def test_decode_stage_checks_ground_truth_size():
    observed, complete = fisheye_frame((64, 48), seed=1)
    decoded = decode_stage(CompletionRequest(png_bytes(observed), gt_image=png_bytes(complete)), 1 << 20)
    assert (decoded.frame.width, decoded.frame.height) == (64, 48) and decoded.gt_image.shape == (48, 64, 3)
    with pytest.raises(ImageError, match="pixel for pixel"):
        decode_stage(CompletionRequest(png_bytes(observed), gt_image=png_bytes(complete[:40])), 1 << 20)


@pytest.mark.parametrize("circle", [(1, 2, 0), (1, 2, -4), (float("inf"), 2, 3), (1, float("nan"), 3)])
def test_impossible_fov_circles_are_refused_before_decoding(circle):
    with pytest.raises(FovError):
        checked_fov_circle(*circle)


def test_batched_pipeline_matches_the_in_process_path(predictor):
    image = fisheye_png((80, 72), seed=2)
    options = OutputOptions(include_confidence=True)
    alone = complete_now(predictor, CompletionRequest(image, outputs=options), 1 << 20)

    async def served():
        batcher = Batcher(predictor.run_batch, max_batch_size=4, max_delay_s=0.0, max_queue=8)
        batcher.start()
        pipeline = CompletionPipeline(predictor, batcher, max_pixels=1 << 20, threads=2)
        try:
            return await pipeline.run(CompletionRequest(image, outputs=options))
        finally:
            await batcher.close()
            pipeline.close()

    result = asyncio.run(served())
    assert result.metrics.batch_size == 1
    for name in ("completed_image_png", "label_png", "label_color_png", "confidence_png"):
        served_png, alone_png = getattr(result.outputs, name), getattr(alone.outputs, name)
        np.testing.assert_array_equal(decode_png(served_png), decode_png(alone_png))
    assert result.metrics.class_fractions == alone.metrics.class_fractions
    assert result.metrics.mean_confidence == alone.metrics.mean_confidence


def test_a_lone_request_borrows_a_spare_core_and_gets_the_same_answer(predictor):
    image = fisheye_png((96, 80), seed=3)
    options = OutputOptions(include_confidence=True, include_source=True)
    alone = complete_now(predictor, CompletionRequest(image, outputs=options), 1 << 20)
    offered: list[tuple[str, int]] = []  # (work, requests in flight) of each part handed to the spare pool

    async def served(concurrent: int):
        pipeline.batcher = Batcher(predictor.run_batch, max_batch_size=4, max_delay_s=0.0, max_queue=8)
        pipeline.batcher.start()
        try:
            requests = [CompletionRequest(image, outputs=options) for _ in range(concurrent)]
            return await asyncio.gather(*(pipeline.run(request) for request in requests))
        finally:
            await pipeline.batcher.close()

    pipeline = CompletionPipeline(predictor, None, max_pixels=1 << 20, threads=2, spare_threads=1)
    submit = pipeline._spare.submit

    def recorded_submit(work, *args):
        offered.append((work.__name__, pipeline._in_flight))
        return submit(work, *args)

    pipeline._spare.submit = recorded_submit
    try:
        (lone,) = asyncio.run(served(1))
        assert sorted(offered) == [("_encode_small", 1), ("frame_fill", 1), ("summarize_stage", 1)]
        offered.clear()
        crowd = asyncio.run(served(4))
    finally:
        pipeline.close()
    assert all(in_flight < 2 for _, in_flight in offered)  # under load nothing is borrowed
    for result in (lone, *crowd):
        for name in ("completed_image_png", "label_png", "label_color_png", "confidence_png", "source_png"):
            np.testing.assert_array_equal(
                decode_png(getattr(result.outputs, name)), decode_png(getattr(alone.outputs, name))
            )
