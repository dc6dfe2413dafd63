"""Shared fixtures: small seeded weights so tests exercise the real model at low CPU cost."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from model.registry import create_model, get_config
from model.weights import save_weights

# Native size of the test weights: the smallest size at which every component is exercised
# (stride-32 map 4x4, PCA on a 32x32 map with 8x8 patches -> 4x4 tokens).
TEST_MODEL_SIZE = 128


def make_weights(
    out_dir: Path, variant: str = "fishdreamer-compact", img_size: int = TEST_MODEL_SIZE, seed: int = 0
) -> Path:
    config = get_config(variant, img_size=img_size)
    torch.manual_seed(seed)
    model = create_model(config)
    return save_weights(model, config, out_dir, {"source": "tests (untrained)", "seed": seed})


@pytest.fixture(scope="session", autouse=True)
def session_cache(tmp_path_factory: pytest.TempPathFactory):
    """One ONNX-export and runtime-probe cache for the whole run (servers included), never the user's."""
    import os

    previous = os.environ.get("FISHDREAMER_CACHE")
    os.environ["FISHDREAMER_CACHE"] = str(tmp_path_factory.mktemp("fishdreamer-cache"))
    yield Path(os.environ["FISHDREAMER_CACHE"])
    if previous is None:
        del os.environ["FISHDREAMER_CACHE"]
    else:
        os.environ["FISHDREAMER_CACHE"] = previous


@pytest.fixture(scope="session")
def compact_weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Seeded, untrained compact weights at 128 px (a directory in the project's format)."""
    return make_weights(tmp_path_factory.mktemp("weights") / "compact-128")


@pytest.fixture(scope="session")
def shared_server(compact_weights: Path):
    """One real ``fishdreamer serve`` for all tests that only send it requests (saves a start per suite)."""
    from tests.service_support import SHARED_SERVER_SETTINGS, start_server

    process = start_server(compact_weights, **SHARED_SERVER_SETTINGS)
    yield process
    assert process.terminate() == 0, process.log()


@pytest.fixture(scope="session")
def otlp_receiver():
    """A real OTLP/HTTP trace receiver in this process (tests/otlp_receiver.py)."""
    from tests.otlp_receiver import OtlpReceiver

    with OtlpReceiver() as receiver:
        yield receiver


@pytest.fixture(scope="session")
def observed_server(compact_weights: Path, otlp_receiver):
    """A real ``fishdreamer serve`` exporting traces to ``otlp_receiver``, with camera health quick to react
    (redetection every 3rd frame, 4 px drift, 50 cameras): the tracing and camera health suites share it."""
    from tests.service_support import start_server

    with pytest.MonkeyPatch.context() as env:
        env.setenv("OTEL_TRACES_EXPORTER", "otlp")
        env.setenv("OTEL_EXPORTER_OTLP_TRACES_ENDPOINT", otlp_receiver.endpoint)
        env.setenv("OTEL_SERVICE_NAME", "fishdreamer-under-test")
        env.setenv("OTEL_BSP_SCHEDULE_DELAY", "50")  # ms: spans reach the receiver soon after the request
        process = start_server(
            compact_weights,
            max_batch_size=4,
            max_batch_delay_ms=50,
            batch_wait="delay",
            log_format="json",
            camera_redetect_every=3,
            camera_drift_px=4,
            camera_health_max_cameras=50,
        )
    yield process
    assert process.terminate() == 0, process.log()
