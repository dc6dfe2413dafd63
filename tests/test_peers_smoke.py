"""bench/peers: each peer whose venv exists (bench/peers/setup; CI builds none) answers a frame correctly."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from bench.loadgen import ImageChecker, camera_frames
from bench.peers.run import make_sender, peer_python, start_peer
from bench.peers.stages import PeerSettings


@pytest.mark.parametrize("peer", ["triton", "litserve", "ray", "bentoml", "mlserver"])
def test_a_peer_serves_the_same_checked_answer(peer: str, compact_weights: Path, tmp_path: Path) -> None:
    if not peer_python(peer).exists():
        pytest.skip(f"no bench/peers/.venv-{peer} (bench/peers/setup {peer})")
    import httpx

    settings = PeerSettings(str(compact_weights), "onnxruntime", 1, 2, 5.0)
    frames = camera_frames(2, 320, 240)
    served = start_peer(peer, settings, tmp_path)
    try:

        async def two_answers() -> list[tuple[bool, int, str]]:
            async with httpx.AsyncClient(base_url=served.url, timeout=300) as client:
                send = make_sender(peer, client, served.path, frames, ImageChecker(frames))
                return await asyncio.gather(send(0), send(1))

        answers = asyncio.run(two_answers())
    finally:
        served.stop()
    assert [ok for ok, _, _ in answers] == [True, True], answers  # observed pixels preserved, in each peer's protocol
    assert all(1 <= batch <= 2 for _, batch, _ in answers)
