"""Offline data: batched collection, the dataset file format, corrupt-file errors."""

import json
import os

import pytest
import torch

import voila
from voila.envs.floor_positioning import next_states_of
from voila.learning.data import DATASET_FILE, HEADER_FILE, REQUIRED_HEADER, collect, load_dataset, save_dataset
from voila.learning.io import CorruptFileError, read_tensors, sha256_file, write_tensors


@pytest.fixture(scope="module")
def small():
    p = voila.make("floor-positioning")
    return collect(p.true_model, p.task, 3000, seed=3, num_envs=64, problem=p.name)


def test_collect_rows_follow_the_simulator(small):
    d = small
    assert len(d) == 3000 and d.states.dtype == torch.float32 and d.actions.dtype == torch.int64
    for k in REQUIRED_HEADER:
        assert k in d.header
    assert d.header["policy"] == "uniform" and d.header["num_transitions"] == 3000
    # transitions are the true deterministic moves (checked in float64 on the float32-stored rows)
    expect = next_states_of(d.states.double(), d.actions).float()
    assert torch.allclose(d.next_states, expect, atol=1e-6)
    # episodes are contiguous, steps count up from 0, consecutive rows chain s' -> s
    assert bool((d.episodes[1:] >= d.episodes[:-1]).all())
    same = d.episodes[1:] == d.episodes[:-1]
    assert bool((d.steps[1:][same] == d.steps[:-1][same] + 1).all())
    assert torch.equal(d.states[1:][same], d.next_states[:-1][same])
    assert bool((d.steps[1:][~same] == 0).all())
    # the uniform policy: every action near 1/9 of the rows
    freq = torch.bincount(d.actions, minlength=9).double() / len(d)
    assert float((freq - 1 / 9).abs().max()) < 0.03
    # observations: noise around the true readings has std 0.01
    from voila.envs.floor_positioning import observation_means

    resid = d.observations.double() - observation_means(d.next_states.double())
    assert 0.009 < float(resid.std()) < 0.011


def test_collect_50k_records_its_time():
    """The paper's data size; how fast it is collected is a number, reported in the header (and by
    ``voila collect``), not a test."""
    p = voila.make("floor-positioning")
    d = collect(p.true_model, p.task, 50_000, seed=0, problem=p.name)
    assert len(d) == 50_000 and d.header["num_transitions"] == 50_000
    assert d.header["collection_time_s"] > 0


def test_save_load_round_trip(small, tmp_path):
    save_dataset(small, tmp_path / "d")
    back = load_dataset(tmp_path / "d")
    for f in ("states", "actions", "next_states", "observations", "episodes", "steps", "terminated"):
        assert torch.equal(getattr(back, f), getattr(small, f))
    assert back.header == small.header
    digest = sha256_file(tmp_path / "d" / DATASET_FILE)
    assert json.loads((tmp_path / "d" / "header.json").read_text()) == {**small.header, "sha256": digest}
    assert not [n for n in os.listdir(tmp_path / "d") if n.endswith(".tmp")]


def test_split_is_by_episode(small):
    train, held = small.split(0.1, seed=0)
    assert len(train) + len(held) == len(small) and len(held) > 0
    assert not set(train.episodes.tolist()) & set(held.episodes.tolist())


def test_corrupt_files_are_named(small, tmp_path):
    path = tmp_path / "d"
    save_dataset(small, path)
    raw = (path / DATASET_FILE).read_bytes()
    (path / DATASET_FILE).write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CorruptFileError, match=r"dataset.safetensors is damaged.*recreate it with `voila collect "
                                               f"{small.header['problem']} --transitions {len(small)} "):
        load_dataset(path)
    (path / HEADER_FILE).unlink()  # as datasets written before header.json held the sha256
    with pytest.raises(CorruptFileError, match="not a readable safetensors"):
        load_dataset(path)
    with pytest.raises(FileNotFoundError, match="voila collect"):
        load_dataset(tmp_path / "missing")

    def rewrite(change=None, header=None, drop=None):
        t = {f: getattr(small, f).clone() for f in ("states", "actions", "next_states", "observations", "episodes",
                                                    "steps", "terminated")}
        if change:
            change(t)
        if drop:
            del t[drop]
        write_tensors(path / DATASET_FILE, t, header or small.header)

    rewrite(lambda t: t["states"].__setitem__((5, 0), float("nan")))
    with pytest.raises(CorruptFileError, match="states contains 1 NaN"):
        load_dataset(path)
    rewrite(lambda t: t.__setitem__("actions", t["actions"].to(torch.int32)))
    with pytest.raises(CorruptFileError, match="actions has dtype"):
        load_dataset(path)
    rewrite(lambda t: t.__setitem__("observations", t["observations"][:, :3].contiguous()))
    with pytest.raises(CorruptFileError, match="observations has shape"):
        load_dataset(path)
    rewrite(header={**small.header, "version": 99})
    with pytest.raises(CorruptFileError, match="version 99"):
        load_dataset(path)
    rewrite(drop="episodes")
    with pytest.raises(CorruptFileError, match="lacks the arrays"):
        load_dataset(path)


def test_interrupted_write_leaves_old_file(small, tmp_path, monkeypatch):
    path = tmp_path / "x.safetensors"
    write_tensors(path, {"a": torch.ones(3)}, {"v": 1})

    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(KeyboardInterrupt):
        write_tensors(path, {"a": torch.zeros(3)}, {"v": 2})
    monkeypatch.undo()
    t, meta = read_tensors(path)
    assert torch.equal(t["a"], torch.ones(3)) and meta == {"v": 1}
    assert os.listdir(tmp_path) == ["x.safetensors"]


def test_sharded_collection_merges_resumes_and_records_its_shards(tmp_path, capsys):
    from voila.learning.data import SHARD_SEED_STRIDE, collect_problem, collect_sharded, shard_plan

    problem = voila.make("floor-positioning")
    assert shard_plan(10, 7, 3) == [(4, 7), (3, 7 + SHARD_SEED_STRIDE), (3, 7 + 2 * SHARD_SEED_STRIDE)]
    with pytest.raises(ValueError, match="shards must be between 1 and the number of transitions"):
        shard_plan(10, 0, 11)
    # one shard is the unsharded collection, header and all
    one = collect_sharded(problem, 500, tmp_path / "one", seed=3, shards=1, num_envs=16)
    plain = collect_problem(problem, 500, seed=3, num_envs=16)
    assert torch.equal(one.states, plain.states) and "shards" not in load_dataset(tmp_path / "one").header
    # three shards: the shards' rows in order, episode ids unique, the header says how it was made
    data = collect_sharded(problem, 500, tmp_path / "three", seed=3, shards=3, num_envs=16)
    parts = [collect_problem(problem, n, s, num_envs=16) for n, s in shard_plan(500, 3, 3)]
    assert torch.equal(data.next_states, torch.cat([p.next_states for p in parts]))
    assert data.header["shards"] == 3 and data.header["num_episodes"] == sum(p.header["num_episodes"] for p in parts)
    assert int(torch.unique(data.episodes).numel()) == data.header["num_episodes"]
    loaded = load_dataset(tmp_path / "three")
    assert set(loaded.header) == set(plain.header) | {"shards"}
    # an interrupted collection keeps its finished shards and collects only the others
    calls = []

    def counting(problem, todo, num_envs, episode_length):
        for k, n, s in todo:
            calls.append(k)
            yield k, collect_problem(problem, n, s, num_envs, episode_length)
            if len(calls) == 2:
                raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        collect_sharded(problem, 500, tmp_path / "cut", seed=3, shards=3, num_envs=16, map_shards=counting)
    assert sorted(p.name for p in (tmp_path / "cut" / "shards").iterdir()) == ["shard-000-of-003", "shard-001-of-003"]
    calls.clear()
    resumed = collect_sharded(problem, 500, tmp_path / "cut", seed=3, shards=3, num_envs=16, map_shards=counting)
    assert calls == [2] and "2 of the 3 shards collected already" in capsys.readouterr().out
    assert torch.equal(resumed.observations, data.observations) and not (tmp_path / "cut" / "shards").exists()
    # a saved shard whose episodes started elsewhere is collected again
    calls.clear()
    with pytest.raises(KeyboardInterrupt):
        collect_sharded(problem, 500, tmp_path / "moved", seed=3, shards=3, num_envs=16, map_shards=counting)
    shard = tmp_path / "moved" / "shards" / "shard-000-of-003"
    elsewhere = load_dataset(shard)
    elsewhere.header["start_options"] = {"region": "elsewhere"}
    save_dataset(elsewhere, shard)
    redone = []

    def recording(problem, todo, num_envs, episode_length):
        for k, n, s in todo:
            redone.append(k)
            yield k, collect_problem(problem, n, s, num_envs, episode_length)

    moved = collect_sharded(problem, 500, tmp_path / "moved", seed=3, shards=3, num_envs=16, map_shards=recording)
    assert redone == [0, 2] and torch.equal(moved.observations, data.observations)
    # a header whose shard count is not one is refused on load
    bad = dict(loaded.header, shards=0)
    with pytest.raises(CorruptFileError, match="shards is 0"):
        save_dataset(voila.learning.Dataset(*(getattr(loaded, f) for f in
                                              ("states", "actions", "next_states", "observations", "episodes",
                                               "steps", "terminated")), header=bad), tmp_path / "bad")
