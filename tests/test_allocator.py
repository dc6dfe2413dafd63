"""The server keeps freed frame buffers for the next frame instead of faulting them in again."""

from __future__ import annotations

import platform

import httpx
import pytest

from service.core.allocator import keep_freed_memory
from tests.service_support import fisheye_png, start_server

pytestmark = pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="the tuning is glibc's mallopt")


def test_zero_leaves_glibc_alone_and_a_threshold_is_applied():
    assert keep_freed_memory(0).startswith("glibc's defaults")
    assert "keep up to 64 MiB" in keep_freed_memory(64)


def _minor_faults(pid: int) -> int:
    with open(f"/proc/{pid}/stat") as stat:
        return int(stat.read().rsplit(")", 1)[1].split()[7])  # minflt: the 10th field of proc(5)'s stat


def _faults_per_frame(weights, frames: list[bytes], **settings) -> float:
    server = start_server(weights, **settings)
    try:
        with httpx.Client(base_url=server.url, timeout=120) as client:
            send = [client.post("/complete", content=f, headers={"content-type": "image/png"}) for f in frames[:2]]
            assert [r.status_code for r in send] == [200, 200]  # warm: first-frame buffers are allocated anyway
            before = _minor_faults(server.process.pid)
            for frame in frames * 2:
                assert client.post("/complete", content=frame, headers={"content-type": "image/png"}).status_code == 200
            return (_minor_faults(server.process.pid) - before) / (2 * len(frames))
    finally:
        assert server.terminate() == 0, server.log()


@pytest.mark.slow
def test_a_camera_sized_frame_does_not_fault_its_buffers_in_again(compact_weights):
    frames = [fisheye_png((1280, 960), seed=900 + i) for i in range(3)]
    tuned = _faults_per_frame(compact_weights, frames)  # the default: 128 MiB
    untuned = _faults_per_frame(compact_weights, frames, malloc_trim_threshold_mib=0)
    # glibc's defaults return each frame's ~17 MB of buffers to the OS: thousands of faults per frame
    assert untuned > 3 * tuned and tuned < 1500, (tuned, untuned)
