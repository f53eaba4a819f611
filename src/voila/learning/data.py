"""Offline data (the paper's "Offline Data Generation"): D = {xi^(n)}, xi = ((s_i, a_i, o_i))_i.

A uniform random policy runs in the simulator, many episodes at once (batched, no Python loop
over environments), and every transition is recorded as one row:

==================  =========================  ===============================================
field               shape / dtype              meaning
==================  =========================  ===============================================
``states``          ``[N, S]`` float32         s_t
``actions``         ``[N]`` int64              a_t, uniform over the action set
``next_states``     ``[N, S]`` float32         s_{t+1} ~ T(s_t, a_t)
``observations``    ``[N, *obs]`` f32 / uint8  o_{t+1} ~ Z(s_{t+1}, a_t) (images as uint8)
``episodes``        ``[N]`` int64              episode id n (rows of an episode are contiguous)
``steps``           ``[N]`` int64              t within the episode
``terminated``      ``[N]`` bool               the task ended the episode on entering s_{t+1}
==================  =========================  ===============================================

The simulator runs in float64; rows are stored in float32. A dataset is a directory with
``dataset.safetensors`` (arrays, and the JSON header in its metadata) and ``header.json`` (the
same header, for people, plus the ``sha256`` of ``dataset.safetensors``, written after it). Both
are written atomically; loading checks the sha256, the header, shapes, dtypes and finiteness, and
says what is wrong and the ``voila collect`` command that recreates the dataset.

A collection can run in shards (:func:`collect_sharded`, ``voila collect --shards K``, on Ray with
``--ray``): K independent collections of about N / K rows, each with a seed of its own, merged;
the header then holds ``shards: K``, and the dataset depends on the seed and K alone, not on
where the shards ran. One shard is the unsharded collection.
"""

from __future__ import annotations

import json
import math
import shlex
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from voila.learning.io import CorruptFileError, check_sha256, read_json, read_tensors, write_json, write_tensors
from voila.pomdp import Task, WorldModel, check_view

DATASET_VERSION = 1
DATASET_FILE = "dataset.safetensors"
HEADER_FILE = "header.json"
REQUIRED_HEADER = (
    "problem",
    "version",
    "seed",
    "policy",
    "num_transitions",
    "num_episodes",
    "collection_time_s",
    "state_dim",
    "obs_shape",
    "obs_dtype",
    "num_actions",
)
FIELDS = ("states", "actions", "next_states", "observations", "episodes", "steps", "terminated")


@dataclass
class Dataset:
    """Transitions of a uniform random policy; fields as in the module docstring, ``header`` a dict."""

    states: torch.Tensor  # [N, S] float32, s_t
    actions: torch.Tensor  # [N] int64, a_t
    next_states: torch.Tensor  # [N, S] float32, s_{t+1}
    observations: torch.Tensor  # [N, *obs_shape] float32 or uint8, o_{t+1}
    episodes: torch.Tensor  # [N] int64, episode id
    steps: torch.Tensor  # [N] int64, step within the episode
    terminated: torch.Tensor  # [N] bool, episode ended by the task at s_{t+1}
    header: dict  # problem, version, seed, policy, num_transitions, num_episodes, collection_time_s, ...

    def __len__(self) -> int:
        return self.states.shape[0]

    @property
    def state_dim(self) -> int:
        return self.states.shape[1]

    @property
    def obs_shape(self) -> tuple[int, ...]:
        return tuple(self.observations.shape[1:])

    @property
    def num_actions(self) -> int:
        return int(self.header["num_actions"])

    @property
    def is_image(self) -> bool:
        """Whether observations are uint8 images (the header's ``obs_dtype``)."""
        return self.header.get("obs_dtype") == "uint8"

    def subset(self, index: torch.Tensor) -> Dataset:
        """The rows ``index`` (a view of the same header)."""
        return Dataset(*(getattr(self, f)[index] for f in FIELDS), header=dict(self.header))

    def split(self, holdout_fraction: float = 0.05, seed: int = 0) -> tuple[Dataset, Dataset]:
        """(train, held-out), split by whole episodes: ``round(holdout_fraction * E)`` episodes held out."""
        ids = torch.unique(self.episodes)
        g = torch.Generator().manual_seed(seed)
        perm = ids[torch.randperm(len(ids), generator=g)]
        n_hold = max(1, round(holdout_fraction * len(ids))) if holdout_fraction > 0 else 0
        held = torch.isin(self.episodes, perm[:n_hold])
        return self.subset(~held), self.subset(held)


def collect(
    world_model: WorldModel,
    task: Task,
    num_transitions: int,
    seed: int = 0,
    num_envs: int = 256,
    episode_length: int | None = None,
    problem: str = "custom",
    start_states: Callable[..., torch.Tensor] | None = None,
    state_kinds: tuple[str, ...] | None = None,
    split: str = "default",
    observation_view: Sequence[Sequence[float]] | None = None,
) -> Dataset:
    """Run a uniform random policy in ``num_envs`` parallel episodes until ``num_transitions`` rows.

    Episodes start from ``start_states(n, generator=...) -> [n, S]`` (default: the task's initial
    distribution), end when the task terminates or after ``episode_length`` steps (default
    ``task.max_steps``), and are immediately restarted in the same slot. The first
    ``num_transitions`` rows in time order are kept (so the last episodes may be cut short), then
    ordered by episode. ``problem``, ``split``, ``state_kinds`` (default all continuous) and
    ``observation_view`` (the matrix V [F, S] of the view V s' the learned observation side sees;
    default all of s') go into the header, for the learned models.
    """
    if num_transitions < 1:
        raise ValueError(f"num_transitions must be at least 1, got {num_transitions}")
    if num_envs < 1:
        raise ValueError(f"num_envs must be at least 1, got {num_envs}")
    episode_length = int(episode_length or task.max_steps)
    num_envs = min(num_envs, num_transitions)
    t0 = time.perf_counter()
    g = torch.Generator().manual_seed(seed)
    num_rounds = math.ceil(num_transitions / num_envs)
    n = num_rounds * num_envs
    S = world_model.state_dim
    start_states = start_states or task.sample_initial_states
    state_kinds = tuple(state_kinds or ("continuous",) * S)
    if len(state_kinds) != S:
        raise ValueError(f"state_kinds has {len(state_kinds)} entries for {S} state dimensions")
    if observation_view is not None:
        check_view(observation_view, S, "observation_view")
    states = start_states(num_envs, generator=g).to(torch.float64)
    episode = torch.arange(num_envs)
    step = torch.zeros(num_envs, dtype=torch.int64)
    next_episode = num_envs
    rec_s = torch.empty(num_rounds, num_envs, S, dtype=torch.float64)
    rec_s2 = torch.empty_like(rec_s)
    rec_a = torch.empty(num_rounds, num_envs, dtype=torch.int64)
    rec_e = torch.empty_like(rec_a)
    rec_t = torch.empty_like(rec_a)
    rec_done = torch.empty(num_rounds, num_envs, dtype=torch.bool)
    observations = []
    for r in range(num_rounds):
        actions = torch.randint(world_model.num_actions, (num_envs,), generator=g)
        next_states = world_model.sample_next_states(states, actions, generator=g)
        obs = world_model.sample_observations(next_states, actions, generator=g)
        terminated = task.is_terminal(next_states)
        rec_s[r], rec_a[r], rec_s2[r], rec_e[r], rec_t[r], rec_done[r] = (
            states, actions, next_states, episode, step, terminated)
        observations.append(obs if obs.dtype == torch.uint8 else obs.to(torch.float32))
        step = step + 1
        ended = terminated | (step >= episode_length)
        k = int(ended.sum())
        if k:
            fresh = start_states(k, generator=g).to(torch.float64)
            states = next_states.clone()
            states[ended] = fresh
            episode = episode.clone()
            episode[ended] = torch.arange(next_episode, next_episode + k)
            next_episode += k
            step = torch.where(ended, torch.zeros_like(step), step)
        else:
            states = next_states
    obs_all = torch.stack(observations).reshape(n, *world_model.obs_shape)[:num_transitions]
    flat = lambda x: x.reshape(n, *x.shape[2:])[:num_transitions]  # noqa: E731
    e = flat(rec_e)
    order = torch.sort(e * episode_length + flat(rec_t), stable=True).indices
    _, e_dense = torch.unique(e[order], return_inverse=True)
    elapsed = time.perf_counter() - t0
    data = Dataset(
        states=flat(rec_s)[order].to(torch.float32),
        actions=flat(rec_a)[order],
        next_states=flat(rec_s2)[order].to(torch.float32),
        observations=obs_all[order],
        episodes=e_dense,
        steps=flat(rec_t)[order],
        terminated=flat(rec_done)[order],
        header={},
    )
    data.header = {
        "problem": problem,
        "split": split,
        "state_kinds": list(state_kinds),
        "observation_view": None if observation_view is None else [[float(c) for c in r] for r in observation_view],
        "version": DATASET_VERSION,
        "seed": seed,
        "policy": "uniform",
        "num_transitions": num_transitions,
        "num_episodes": int(e_dense.max()) + 1,
        "collection_time_s": round(elapsed, 6),
        "state_dim": S,
        "obs_shape": list(world_model.obs_shape),
        "obs_dtype": "uint8" if obs_all.dtype == torch.uint8 else "float32",
        "num_actions": world_model.num_actions,
        "num_envs": num_envs,
        "episode_length": episode_length,
        "state_dtype": "float32",
    }
    return data


def collect_problem(problem, num_transitions: int, seed: int = 0, num_envs: int | None = None,
                    episode_length: int | None = None) -> Dataset:
    """:func:`collect` in a :class:`~voila.problems.Problem`'s simulator, from its split's start
    states, with the spec's collection settings unless ``num_envs`` / ``episode_length`` are given;
    the header records the split's ``start_options`` (:func:`start_options_of`)."""
    spec = problem.spec
    data = collect(problem.simulator, problem.task, num_transitions, seed=seed,
                   num_envs=num_envs or spec.collect_envs,
                   episode_length=episode_length or spec.collect_episode_length, problem=problem.name,
                   start_states=problem.sample_start_states, state_kinds=problem.state_kinds, split=problem.split,
                   observation_view=spec.observation_view)
    data.header["start_options"] = start_options_of(problem)
    return data


def start_options_of(problem) -> dict:
    """The options its split's episodes start with, as a dataset header records them (JSON types)."""
    return json.loads(json.dumps(dict(problem.spec.splits[problem.split].start_options)))


SHARD_SEED_STRIDE = 1_000_003  # shard k of a collection seeded s collects with seed s + k * stride


def shard_plan(num_transitions: int, seed: int, shards: int) -> list[tuple[int, int]]:
    """``(transitions, seed)`` of each of ``shards`` shards of a collection: near-equal sizes (the
    first ones one row larger), shard k seeded ``seed + k * SHARD_SEED_STRIDE`` (shard 0 keeps the
    seed: one shard is the unsharded collection)."""
    if shards < 1 or shards > num_transitions:
        raise ValueError(f"shards must be between 1 and the number of transitions ({num_transitions}), got {shards}")
    base, extra = divmod(num_transitions, shards)
    return [(base + (k < extra), seed + k * SHARD_SEED_STRIDE) for k in range(shards)]


def merge_shards(parts: list[Dataset], seed: int, collection_time_s: float) -> Dataset:
    """One dataset of the shards ``parts`` (in shard order) of a collection seeded ``seed``: rows
    concatenated, episode ids made unique (shard k's after shard k - 1's); the header is the
    shards' with the totals, ``seed``, ``collection_time_s`` and ``shards`` (their number)."""
    offsets = torch.tensor([0, *(int(p.header["num_episodes"]) for p in parts)]).cumsum(0)
    fields = {f: torch.cat([getattr(p, f) for p in parts]) for f in FIELDS if f != "episodes"}
    fields["episodes"] = torch.cat([p.episodes + offsets[k] for k, p in enumerate(parts)])
    header = {**parts[0].header, "seed": seed, "num_transitions": sum(len(p) for p in parts),
              "num_episodes": int(offsets[-1]), "collection_time_s": round(collection_time_s, 6),
              "shards": len(parts)}
    return Dataset(**fields, header=header)


def collect_sharded(problem, num_transitions: int, directory: str | Path, seed: int = 0, shards: int = 1,
                    num_envs: int | None = None, episode_length: int | None = None, map_shards=None) -> Dataset:
    """:func:`collect_problem` in ``shards`` independent shards (:func:`shard_plan`), each saved
    as a dataset of its own under ``directory/shards/`` as it finishes, then merged
    (:func:`merge_shards`) into ``directory`` and the shard files removed. A shard already saved
    (an interrupted collection) is reused. ``map_shards(problem, plan, num_envs, episode_length)``
    yields ``(k, Dataset)`` for the plan's ``[(k, transitions, seed), ...]`` in any order (default:
    one after another here; :func:`voila.cluster.collect_shards_on_ray` on Ray), so a dataset of
    a given seed and shard count is the same wherever its shards ran."""
    start = time.perf_counter()
    directory = Path(directory)
    plan = shard_plan(num_transitions, seed, shards)
    if shards == 1:
        data = collect_problem(problem, num_transitions, seed, num_envs, episode_length)
        save_dataset(data, directory)
        return data
    folder = directory / "shards"
    paths = [folder / f"shard-{k:03d}-of-{shards:03d}" for k in range(shards)]
    parts: dict[int, Dataset] = {}
    for k, (size, shard_seed) in enumerate(plan):
        try:
            part = load_dataset(paths[k])
        except (FileNotFoundError, CorruptFileError):
            continue
        h = part.header
        if (h.get("problem"), h.get("split"), h.get("num_transitions"), h.get("seed"), h.get("start_options", {})) == (
                problem.name, problem.split, size, shard_seed, start_options_of(problem)):
            parts[k] = part
    todo = [(k, size, shard_seed) for k, (size, shard_seed) in enumerate(plan) if k not in parts]
    if parts:
        print(f"{folder}: {len(parts)} of the {shards} shards collected already; collecting the other {len(todo)}")
    if map_shards is None:
        map_shards = _shards_here
    for k, part in map_shards(problem, todo, num_envs, episode_length):
        save_dataset(part, paths[k])
        parts[k] = part
    data = merge_shards([parts[k] for k in range(shards)], seed, time.perf_counter() - start)
    save_dataset(data, directory)
    for path in paths:
        for name in (DATASET_FILE, HEADER_FILE):
            (path / name).unlink(missing_ok=True)
        path.rmdir()
    folder.rmdir()
    return data


def _shards_here(problem, todo, num_envs, episode_length):
    """``(k, Dataset)`` of each shard ``(k, transitions, seed)`` of ``todo``, collected here in turn."""
    for k, size, shard_seed in todo:
        yield k, collect_problem(problem, size, shard_seed, num_envs, episode_length)


def collect_command(header: dict, directory: str | Path) -> str:
    """The ``voila collect`` command that writes the dataset of ``header`` into ``directory``."""
    words = ["voila", "collect", str(header.get("problem", "PROBLEM")), "--transitions",
             str(header.get("num_transitions", "N")), "--seed", str(header.get("seed", 0))]
    for flag, key in (("--split", "split"), ("--envs", "num_envs"), ("--episode-length", "episode_length"),
                      ("--shards", "shards")):
        if header.get(key) is not None:
            words += [flag, str(header[key])]
    return shlex.join([*words, "--out", str(directory)])


def save_dataset(data: Dataset, directory: str | Path) -> Path:
    """Write ``data`` to ``directory`` (created) atomically, then ``header.json`` with the data's
    sha256; returns the safetensors path."""
    directory = Path(directory)
    validate(data, source=str(directory))
    path = directory / DATASET_FILE
    digest = write_tensors(path, {f: getattr(data, f) for f in FIELDS}, metadata=data.header)
    write_json(directory / HEADER_FILE, {**data.header, "sha256": digest})
    return path


def load_dataset(directory: str | Path) -> Dataset:
    """Read and check a dataset directory (or its ``dataset.safetensors``): the data's sha256
    against ``header.json``'s (datasets written before it was recorded have none), then the header,
    shapes, dtypes and values; :class:`CorruptFileError` names the file and the command that
    recreates it."""
    directory = Path(directory)
    path = directory if directory.suffix == ".safetensors" else directory / DATASET_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no dataset at {path}; create one with `voila collect PROBLEM --out DIR`")
    header_path = path.parent / HEADER_FILE
    recorded = {}
    if header_path.is_file():
        try:
            recorded = read_json(header_path)
        except CorruptFileError as error:
            raise CorruptFileError(f"{error}; recreate the dataset with `voila collect PROBLEM --out {path.parent}`") \
                from error
    fix = f"recreate it with `{collect_command(recorded, path.parent)}`"
    if "sha256" in recorded:
        check_sha256(path, recorded["sha256"], header_path, fix)
    tensors, header = read_tensors(path, fix=fix)
    missing = [f for f in FIELDS if f not in tensors]
    if missing:
        raise CorruptFileError(f"{path} lacks the arrays {missing}; {fix}")
    data = Dataset(*(tensors[f] for f in FIELDS), header=header)
    validate(data, source=str(path))
    return data


def validate(data: Dataset, source: str = "dataset") -> None:
    """Check header, shapes, dtypes, finiteness and action range; raise :class:`CorruptFileError`."""
    h = data.header
    missing = [k for k in REQUIRED_HEADER if k not in h]
    if missing:
        raise CorruptFileError(f"{source}: header lacks {missing}")
    if h["version"] != DATASET_VERSION:
        raise CorruptFileError(f"{source}: dataset version {h['version']} is not the supported {DATASET_VERSION}")
    n, S = int(h["num_transitions"]), int(h["state_dim"])
    obs_shape = tuple(h["obs_shape"])
    expect = {
        "states": ((n, S), (torch.float32,)),
        "next_states": ((n, S), (torch.float32,)),
        "actions": ((n,), (torch.int64,)),
        "observations": ((n, *obs_shape), (torch.uint8,) if h["obs_dtype"] == "uint8" else (torch.float32,)),
        "episodes": ((n,), (torch.int64,)),
        "steps": ((n,), (torch.int64,)),
        "terminated": ((n,), (torch.bool,)),
    }
    for field, (shape, dtypes) in expect.items():
        x = getattr(data, field)
        if tuple(x.shape) != shape:
            raise CorruptFileError(f"{source}: {field} has shape {list(x.shape)}, the header says {list(shape)}")
        if x.dtype not in dtypes:
            raise CorruptFileError(f"{source}: {field} has dtype {x.dtype}, expected {dtypes[0]}")
        if x.is_floating_point() and not bool(torch.isfinite(x).all()):
            bad = int((~torch.isfinite(x)).sum())
            raise CorruptFileError(f"{source}: {field} contains {bad} NaN or infinite values")
    if n and (int(data.actions.min()) < 0 or int(data.actions.max()) >= int(h["num_actions"])):
        raise CorruptFileError(f"{source}: actions outside 0..{int(h['num_actions']) - 1}")
    if "shards" in h and not (isinstance(h["shards"], int) and 1 <= h["shards"] <= max(n, 1)):
        raise CorruptFileError(f"{source}: the header's shards is {h['shards']!r}, not a shard count between 1 and {n}")
    if n and int(torch.unique(data.episodes).numel()) != int(h["num_episodes"]):
        raise CorruptFileError(f"{source}: {int(torch.unique(data.episodes).numel())} episodes, header says {h['num_episodes']}")
