"""``fishdreamer batch --engine ray --ray-address`` against a two-node Ray cluster on loopback, as a fleet runs it.

``ray.cluster_utils.Cluster`` (tests/ray_two_nodes.py) starts a head and a second node (each its own raylet,
one CPU and a custom resource) on 127.0.0.1; the CLI runs as its own process and joins by the GCS address.
Then Ray's own tables (GCS: actors, task events) say where things ran: one model actor on each node, and the reads
of the local folder on the driver's node (``local://``). Outputs must equal ``--engine grpc``'s.
Bounded: four 64x48 frames, 150 MiB object store per node, every wait with a timeout.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from service.batch.ray_batch import LOOPBACK_ONLY
from service.cli import main
from tests.service_support import REPO, decode_png, fisheye_png, start_server

pytest.importorskip("ray", reason="Ray Data is an optional extra: pip install 'ray[data]'")

FRAMES = 4


class TwoNodes:
    """tests/ray_two_nodes.py: the cluster in a process of its own, asked where the last job ran."""

    def __init__(self, log: Path) -> None:
        env = {**os.environ, **LOOPBACK_ONLY}
        self.log = log
        self.process = subprocess.Popen(
            [sys.executable, "-m", "tests.ray_two_nodes"],
            cwd=REPO,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=log.open("w"),  # Ray's own start-up chatter, shown when something fails
            text=True,
        )
        started = self._answer(timeout_s=120)
        self.address, self.nodes = started["address"], set(started["nodes"])

    def _answer(self, timeout_s: float) -> dict:
        ready, _, _ = select.select([self.process.stdout], [], [], timeout_s)
        assert ready, f"tests/ray_two_nodes.py said nothing in {timeout_s} s:\n{self.log_tail()}"
        line = self.process.stdout.readline()
        assert line, f"tests/ray_two_nodes.py exited with {self.process.wait(timeout=30)}:\n{self.log_tail()}"
        return json.loads(line)

    def log_tail(self) -> str:
        return self.log.read_text(errors="replace")[-3000:]

    def where_the_last_job_ran(self) -> dict:
        self.process.stdin.write("report\n")
        self.process.stdin.flush()
        return self._answer(timeout_s=60)

    def stop(self) -> None:
        self.process.stdin.close()  # the helper shuts its nodes down
        try:
            self.process.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    nodes = TwoNodes(tmp_path_factory.mktemp("ray") / "two_nodes.log")
    yield nodes
    nodes.stop()


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    folder = tmp_path_factory.mktemp("frames")
    for index in range(FRAMES):
        (folder / f"f{index}.png").write_bytes(fisheye_png((64, 48), seed=80 + index))
    return folder


def fleet_batch(cluster, frames, out, weights) -> subprocess.CompletedProcess:
    """The CLI as a separate driver process, joining the cluster by address (two actors, one CPU each)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("FISHDREAMER_") or k == "FISHDREAMER_CACHE"}
    env.update(LOOPBACK_ONLY)  # the driver's node address is then 127.0.0.1, where both raylets are
    args = ["batch", str(frames), "--engine", "ray", "--ray-address", cluster.address, "--out", str(out)]
    args += ["--replicas", "2", "--cpus-per-replica", "1", "--batch-size", "1"]
    args += ["--weights", str(weights), "--device", "cpu", "--torch-threads", "1"]
    code = "import sys; from service.cli import main; sys.exit(main())"
    return subprocess.run(
        [sys.executable, "-c", code, *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=300
    )


def test_a_two_node_cluster_completes_what_the_grpc_engine_does(tmp_path, cluster, frames, compact_weights, capsys):
    server = start_server(compact_weights, max_batch_size=1, max_batch_delay_ms=0)
    try:
        assert main(["batch", str(frames), "--grpc", server.grpc_address, "--out", str(tmp_path / "grpc")]) == 0
    finally:
        assert server.terminate() == 0, server.log()

    done = fleet_batch(cluster, frames, tmp_path / "ray", compact_weights)
    assert done.returncode == 0, done.stderr[-3000:]
    assert f"{FRAMES}/{FRAMES} frames completed" in done.stdout

    ran = cluster.where_the_last_job_ran()
    assert len(cluster.nodes) == 2 and set(ran["actor_nodes"]) == cluster.nodes, (ran, cluster.nodes)  # both
    assert ran["read_nodes"] == [ran["driver_node"]], ran  # local://: the folder is read on the driver's node

    by_grpc, by_ray = tmp_path / "grpc", tmp_path / "ray"
    assert sorted(p.name for p in by_ray.iterdir()) == sorted(p.name for p in by_grpc.iterdir())
    for index in range(FRAMES):
        for suffix in ("_completed.png", "_label.png", "_label_color.png"):
            np.testing.assert_array_equal(
                decode_png((by_ray / f"f{index}{suffix}").read_bytes()),
                decode_png((by_grpc / f"f{index}{suffix}").read_bytes()),
                err_msg=f"f{index}{suffix}",
            )
