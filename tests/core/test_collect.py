"""Collection: resumable after a crash, idempotent, independent of shard layout and order;
CollectSpec and DataConfig validation."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pydantic import ValidationError

from hjepa_core.configs.data import CollectSpec, DataConfig
from hjepa_core.configs.env import EnvConfig
from hjepa_core.configs.policy import PolicyMix
from hjepa_core.configs.seeds import MAX_DATA_SEED, MAX_TRAJECTORIES
from hjepa_core.data import collect, collect_shard, finalize, open_dataset, policy_name, shard_count

TINY = EnvConfig(task="reach", obs_mode="pixels", image_size=16, episode_steps=10)
SPEC = CollectSpec(env=TINY, trajectories=6, shard_size=2)
# for the kill test: enough shards that the process is still busy when shard 0 lands
KILL_SPEC = CollectSpec(env=EnvConfig(task="push", obs_mode="pixels", image_size=16, episode_steps=30), trajectories=40, shard_size=2)


def shard_bytes(out):
    return {p.name: p.read_bytes() for p in sorted(out.glob("shard-*"))}


def assert_same_dataset(a, b):
    da, db = open_dataset(a), open_dataset(b)
    assert da.manifest == db.manifest and da.manifest.content_hash() == db.manifest.content_hash()
    assert shard_bytes(a) == shard_bytes(b)
    for key in da.observations:
        np.testing.assert_array_equal(da.observations[key], db.observations[key])
    np.testing.assert_array_equal(da.actions, db.actions)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "reach"
    collect(SPEC, out)
    return out


def test_crash_mid_way_resumes_to_the_same_dataset(reference, tmp_path):
    out = tmp_path / "resumed"
    assert collect(SPEC, out, shards=[0]) is None  # shard 0 done, dataset not finished
    # simulate a crash: a half-written temp file for shard 1 and a shard 2 file without its info
    # file (killed between the two renames), truncated for good measure
    (out / ".shard-00001.npz.tmp-999-deadbeef").write_bytes(b"PK\x03\x04 partial")
    (out / "shard-00002.npz").write_bytes((reference / "shard-00002.npz").read_bytes()[:500])
    kept = (out / "shard-00000.npz").stat().st_mtime_ns
    manifest = collect(SPEC, out)
    assert manifest is not None and (out / "COMPLETE").is_file()
    assert (out / "shard-00000.npz").stat().st_mtime_ns == kept  # finished shard kept, not redone
    assert not list(out.glob(".*.tmp-*"))  # leftovers removed
    assert_same_dataset(out, reference)


def test_a_shard_failing_its_checksum_is_redone(reference, tmp_path):
    out = tmp_path / "damaged"
    collect(SPEC, out, shards=[0, 1])
    data = bytearray((out / "shard-00001.npz").read_bytes())
    data[-30] ^= 0xFF
    (out / "shard-00001.npz").write_bytes(bytes(data))
    collect(SPEC, out)
    assert_same_dataset(out, reference)


def test_killed_collection_process_resumes_to_the_same_dataset(tmp_path):
    killed, clean = tmp_path / "killed", tmp_path / "clean"
    script = (
        "import sys; from pathlib import Path; from hjepa_core.configs.data import CollectSpec;"
        "from hjepa_core.data import collect;"
        "collect(CollectSpec.model_validate_json(sys.argv[1]), Path(sys.argv[2]))"
    )
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.Popen([sys.executable, "-c", script, KILL_SPEC.model_dump_json(), str(killed)], env=env)
    try:
        deadline = time.monotonic() + 60
        while not (killed / "shard-00000.json").exists():
            assert proc.poll() is None and time.monotonic() < deadline, "collection died before shard 0"
            time.sleep(0.002)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert not (killed / "COMPLETE").exists(), "the process finished before it could be killed"
    collect(KILL_SPEC, killed)
    collect(KILL_SPEC, clean)
    assert_same_dataset(killed, clean)


def test_same_spec_reuses_the_existing_dataset(reference):
    before = {p.name: p.stat().st_mtime_ns for p in reference.iterdir()}
    again = collect(SPEC, reference)
    assert again == open_dataset(reference).manifest
    assert {p.name: p.stat().st_mtime_ns for p in reference.iterdir()} == before  # nothing rewritten


def test_a_directory_of_another_dataset_is_refused(reference):
    other = SPEC.model_copy(update={"data_seed": 1})
    with pytest.raises(ValueError, match="holds dataset"):
        collect(other, reference)


def test_shards_in_any_order_then_finalize_match_one_collect(reference, tmp_path):
    out = tmp_path / "fanned-out"
    assert shard_count(SPEC) == 3
    for index in reversed(range(shard_count(SPEC))):
        if index == 0:
            with pytest.raises(FileNotFoundError, match=r"shards \[0\]"):
                finalize(SPEC, out)
        info = collect_shard(SPEC, index, out)
        assert (info.start, info.stop) == (2 * index, 2 * index + 2)
    finalize(SPEC, out)
    assert_same_dataset(out, reference)


def test_trajectories_do_not_depend_on_the_shard_size(reference, tmp_path):
    other = SPEC.model_copy(update={"shard_size": 4})
    assert other.content_hash() != SPEC.content_hash()
    collect(other, tmp_path / "other")
    a, b = open_dataset(reference), open_dataset(tmp_path / "other")
    np.testing.assert_array_equal(a.observations["pixels"], b.observations["pixels"])
    np.testing.assert_array_equal(a.actions, b.actions)
    assert not np.array_equal(a.actions[0], a.actions[1])  # distinct seeds give distinct trajectories


def test_every_prefix_holds_the_policy_mix():
    mix = PolicyMix(fractions={"random": 0.3, "scripted_reach": 0.5, "scripted_push": 0.2})
    names = [policy_name(mix, i) for i in range(500)]
    for n in range(1, len(names) + 1):
        for name, share in mix.fractions.items():
            assert abs(names[:n].count(name) - share * n) < 3, (name, n)
    assert policy_name(mix, 7) == names[7]  # a pure function of (mix, index)


@pytest.mark.parametrize(
    "field, value",
    [
        ("trajectories", 0),
        ("trajectories", MAX_TRAJECTORIES + 1),
        ("shard_size", 0),
        ("data_seed", -1),
        ("data_seed", MAX_DATA_SEED + 1),
        ("compression_level", 10),
        ("fraction", 0.5),  # not part of a collection: fractions are chosen at load time
    ],
)
def test_invalid_collect_spec_fields_are_named(field, value):
    with pytest.raises(ValidationError, match=field):
        CollectSpec(env=TINY, **{"trajectories": 4, field: value})


def test_invalid_nested_fields_are_named():
    with pytest.raises(ValidationError, match=r"env\.task"):
        CollectSpec.model_validate({"env": {"task": "lift"}, "trajectories": 4})
    with pytest.raises(ValidationError, match=r"policy_mix\.fractions"):
        CollectSpec.model_validate(
            {"env": {"task": "push"}, "trajectories": 4, "policy_mix": {"fractions": {"random": 2}}}
        )
    with pytest.raises(ValueError, match="shard index"):
        SPEC.shard_range(3)


def test_data_config_builds_one_collection_for_all_fractions():
    quarter, full = DataConfig(trajectories=40, fraction=0.25), DataConfig(trajectories=40)
    spec = quarter.collect_spec("push", max_step_m=0.01)
    assert spec == full.collect_spec("push", max_step_m=0.01)
    assert (spec.env.task, spec.trajectories, spec.episode_steps, spec.env.max_step_m) == ("push", 40, 100, 0.01)
    for field, value in [("fraction", 0.0), ("fraction", 1.5), ("image_size", 8), ("obs_mode", "depth")]:
        with pytest.raises(ValidationError, match=field):
            DataConfig(**{field: value})
    with pytest.raises(ValueError, match="image_size"):
        full.collect_spec("reach", image_size=32)


def test_cli_collect_prints_the_summary_and_names_bad_fields(tmp_path, capsys):
    from service.cli import main

    out = tmp_path / "cli"
    args = ["collect", "--task", "push", "--trajectories", "3", "--episode-steps", "5", "--image-size", "16"]
    assert main([*args, "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    manifest = open_dataset(out).manifest
    assert f"dataset {manifest.dataset_hash}" in printed and "3 trajectories x 5 steps" in printed
    assert main([*args[:3], "--trajectories", "0", "--out", str(out)]) == 2
    assert "trajectories" in capsys.readouterr().err



# ---------------------------------------------------------------- one collection over both tasks (§VII-D)

MIXED = DataConfig(trajectories=4, episode_steps=6, obs_mode="state", tasks=("reach", "push"), shard_size=3)


def test_a_mixed_collection_alternates_tasks_in_one_layout(tmp_path):
    spec = MIXED.collect_spec("push")
    assert [spec.task_of(i) for i in range(4)] == ["reach", "push", "reach", "push"]
    collect(spec, tmp_path / "mixed")
    dataset = open_dataset(tmp_path / "mixed")
    block_start = dataset.observations["state"][:, 0, 7:9]
    # Reach has no block (its entries are the origin); Push's block starts on the table, away from it
    assert np.all(block_start[0::2] == 0.0) and np.all(np.linalg.norm(block_start[1::2], axis=1) > 0.0)
    # each trajectory equals the one-task collection's trajectory of the same index and task
    for task, rows in (("reach", slice(0, None, 2)), ("push", slice(1, None, 2))):
        collect(DataConfig(**{**MIXED.model_dump(), "tasks": None}).collect_spec(task), tmp_path / task)
        alone = open_dataset(tmp_path / task)
        np.testing.assert_array_equal(dataset.observations["state"][rows], alone.observations["state"][rows])


def test_a_mixed_collection_is_the_same_for_each_of_its_tasks_and_one_task_hashes_keep():
    assert MIXED.collect_spec("reach") == MIXED.collect_spec("push")
    assert MIXED.collect_spec("reach").env.task == "reach"  # tasks[0]: the canonical form
    one = DataConfig(trajectories=4).collect_spec("push")
    assert "tasks" not in one.model_dump() and "tasks" not in DataConfig().model_dump()
    assert one.content_hash() != MIXED.collect_spec("push").content_hash()


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(tasks=("reach",)), "at least two distinct tasks"),
        (dict(tasks=("push", "push")), "at least two distinct tasks"),
        (dict(tasks=("reach", "lift")), "tasks"),
        (dict(policy_mix=PolicyMix(fractions={"scripted_push": 1.0})), "policy_mix.fractions"),
    ],
)
def test_bad_task_mixes_are_refused_naming_the_field(change, message):
    with pytest.raises(ValueError, match=message):
        DataConfig(**{**MIXED.model_dump(), **change}).collect_spec("reach")


def test_a_mix_must_hold_the_experiment_task_and_env_task_leads():
    with pytest.raises(ValueError, match="must include the task"):
        DataConfig(tasks=("reach", "push")).collect_spec("lift")
    spec = MIXED.collect_spec("reach").model_dump()
    spec["env"]["task"] = "push"
    with pytest.raises(ValidationError, match="tasks\\[0\\]"):
        CollectSpec.model_validate(spec)


def test_cli_collects_both_tasks_into_one_dataset(tmp_path, capsys):
    from service.cli import main

    out = tmp_path / "both"
    assert main(["collect", "--task", "reach", "push", "--trajectories", "2", "--episode-steps", "4",
                 "--obs-mode", "state", "--out", str(out), "--quiet"]) == 0
    assert "task reach+push, 2 trajectories" in capsys.readouterr().out
    assert open_dataset(out).manifest.spec.tasks == ("reach", "push")
