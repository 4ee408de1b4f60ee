"""Several nodes: a 2-node `ray.cluster_utils.Cluster` where the collection's shard tasks land on
both nodes and write into the one artifact store both reach."""

from __future__ import annotations

import pytest
import ray
from ray.cluster_utils import Cluster

from hjepa_core.configs.data import DataConfig
from hjepa_core.data import open_dataset
from workers.artifacts import open_store
from workers.ray_runtime import init_ray, shutdown_ray
from workers.tasks import ray_options, run_collect_shard, run_finalize_collect, shard_count

COLLECT = DataConfig(trajectories=4, shard_size=1, episode_steps=8, image_size=16, obs_mode="pixels").collect_spec(
    "push"
).model_dump(mode="json")


@pytest.fixture(scope="module")
def two_nodes():
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    init_ray(cluster.address)
    yield cluster
    shutdown_ray()
    cluster.shutdown()


def test_shard_tasks_land_on_both_nodes(two_nodes, tmp_path):
    store_uri = tmp_path.as_uri()
    assert sum(node["Alive"] for node in ray.nodes()) == 2
    options = ray_options({"num_cpus": 1, "num_gpus": 0, "memory_mb": 256}) | {"scheduling_strategy": "SPREAD"}
    shards = ray.get(
        [run_collect_shard.options(**options).remote(COLLECT, "multi", i, store_uri) for i in range(shard_count(COLLECT))]
    )
    assert len({s["node_id"] for s in shards}) == 2  # the fan-out used both nodes
    result = ray.get(run_finalize_collect.remote(COLLECT, "multi", store_uri))
    assert result["metrics"]["dataset_trajectories"] == 4.0
    assert open_dataset(open_store(store_uri).open_dir("dataset/multi", verify=True)).num_trajectories == 4
