"""A two-node Ray cluster on loopback, run as its own process for tests/test_ray_cluster.py.

Its own process because Ray reads the loopback setting when first imported, and the test process may
have imported Ray already (tests/test_ray_batch.py). Prints one JSON line {"address", "nodes"} once both
nodes are up; each "report" line on stdin is answered with one JSON line saying where the last other
job ran (its driver's node, its model actors' nodes, its read tasks' nodes, from the GCS tables); end
of stdin shuts the cluster down.
"""

from __future__ import annotations

import json
import os
import sys

from service.batch.ray_batch import LOOPBACK_ONLY

os.environ.update(LOOPBACK_ONLY)  # before Ray's first import: every address is 127.0.0.1

import ray
import ray._private.state as state
from ray.cluster_utils import Cluster
from ray.core.generated import gcs_pb2

LOOPBACK = "127.0.0.1"
ACTOR = "MapWorker(MapBatches(FrameCompleter))"  # the name Ray Data gives the actor pool's workers


def report(address: str) -> dict:
    ray.init(address=address, log_to_driver=False, configure_logging=False)
    try:
        accessor = state.state._connect_and_get_accessor()  # the GCS tables, no dashboard needed
        mine = ray.get_runtime_context().get_job_id()
        jobs = [
            gcs_pb2.JobTableData.FromString(j)
            for j in accessor.get_job_table(skip_submission_job_info_field=True, skip_is_running_tasks_field=True)
        ]
        job = [j for j in jobs if j.job_id.hex() != mine][-1]
        actors = {
            a["Address"]["NodeID"]
            for a in state.actors().values()
            if a["JobID"] == job.job_id.hex() and a["ActorClassName"] == ACTOR
        }
        events = [gcs_pb2.TaskEvents.FromString(e) for e in accessor.get_task_events()]
        reads = {
            e.state_updates.node_id.hex()
            for e in events
            if e.job_id == job.job_id and e.task_info.name.startswith("ReadBinary") and e.state_updates.node_id
        }
        return {
            "driver_node": job.driver_address.node_id.hex(),
            "actor_nodes": sorted(actors),
            "read_nodes": sorted(reads),
        }
    finally:
        ray.shutdown()


def main() -> None:
    # One CPU and a resource of its own per node: two one-CPU actors can only run one on each.
    cluster = Cluster(
        initialize_head=True,
        head_node_args={"num_cpus": 1, "resources": {"head_node": 1}, "node_ip_address": LOOPBACK},
    )
    try:
        cluster.add_node(num_cpus=1, resources={"second_node": 1}, node_ip_address=LOOPBACK)
        cluster.wait_for_nodes(timeout=60)
        nodes = [node.node_id for node in cluster.list_all_nodes()]
        print(json.dumps({"address": cluster.address, "nodes": nodes}), flush=True)
        for line in sys.stdin:
            if line.strip() == "report":
                print(json.dumps(report(cluster.address)), flush=True)
    finally:
        cluster.shutdown()


if __name__ == "__main__":
    main()
