"""The committed gRPC stubs are exactly what ``scripts/gen_proto`` generates from proto/ today."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
COMMITTED = REPO / "client" / "fishdreamer_client" / "grpc_gen"


def test_committed_stubs_match_a_fresh_generation(tmp_path):
    out = tmp_path / "grpc_gen"
    subprocess.run(
        [sys.executable, str(REPO / "scripts" / "gen_proto"), "--out", str(out)],
        check=True,
        capture_output=True,
        cwd=REPO,
    )
    fresh = {p.name: p.read_text() for p in out.iterdir() if p.is_file()}
    committed = {p.name: p.read_text() for p in COMMITTED.iterdir() if p.is_file()}
    assert sorted(fresh) == sorted(committed), "stub files differ; run scripts/gen_proto and commit the stubs"
    stale = [name for name in fresh if fresh[name] != committed[name]]
    assert not stale, f"stale stubs {stale}: run `.venv/bin/python scripts/gen_proto` and commit the stubs"
