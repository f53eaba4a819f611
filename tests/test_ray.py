"""Scale-out on Ray: the same episodes as a local run, a killed worker retried, a raising episode
reported, an interrupted sweep resumed, and the command line's errors. Skipped where Ray is not
installed (`make test` installs the extra, so CI runs them)."""

import dataclasses
import json
import os
import signal
import threading
import time

import pytest
import torch

import voila
from voila.cli import main
from voila.experiments.evaluate import EpisodesFailed, EvaluationConfig, evaluate
from voila.experiments.sweep import Axis, run_sweep

ray = pytest.importorskip("ray", reason="Ray is not installed: pip install -e '.[ray]' (make test installs it)")

from voila.cluster import RayEpisodes  # noqa: E402

DETERMINED = ("seed", "success", "discounted_return", "undiscounted_return", "steps")  # not the timings


def determined(results: dict) -> list[dict]:
    """The per-episode totals a fixed simulation budget fixes (not the planning times)."""
    return [{k: e[k] for k in DETERMINED} for e in results["per_episode"]]


def config(episodes=3, seed=0, simulations=512, particles=500, **kw) -> EvaluationConfig:
    return EvaluationConfig(episodes=episodes, seed=seed, num_particles=particles,
                            planner_options=(("simulations", simulations),), **kw)


@pytest.fixture(scope="module")
def cluster():
    torch.set_num_threads(1)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def problem():
    return voila.make("floor-positioning")


def test_ray_run_gives_the_local_run_s_episodes(cluster, problem, tmp_path, one_thread):
    local = evaluate(problem, config(), json_path=tmp_path / "local.json", progress=False)
    on_ray = evaluate(problem, config(), json_path=tmp_path / "ray.json", progress=False, runner=RayEpisodes())
    assert determined(on_ray) == determined(local)
    assert on_ray["config"]["planner_options"]["simulations"] == 512
    # the episode log is the local run's format: a header, then one record per seed
    lines = (tmp_path / "ray.json.episodes.jsonl").read_text().splitlines()
    assert sorted(json.loads(line)["episode"]["seed"] for line in lines[1:]) == [0, 1, 2]


def test_a_killed_worker_is_restarted_and_its_episode_retried_once(cluster, problem, tmp_path, one_thread):
    slow = config(episodes=4, simulations=2048, particles=2000)
    expected = determined(evaluate(problem, slow, progress=False))
    runner = RayEpisodes(workers=2)
    killed = {}

    def kill_one_mid_episode():
        # the workers' start (a process each, importing torch) took over 60 s on this 2-core machine
        # while a training used both cores; the evaluation waits for them however long it takes
        deadline = time.monotonic() + 600
        while not runner.worker_pids and time.monotonic() < deadline:
            time.sleep(0.05)
        if not runner.worker_pids:
            return  # reported below: no worker started
        time.sleep(0.2)  # an episode takes about a second: the worker is inside its first one
        killed["pid"] = runner.worker_pids[0]
        killed["logged_before"] = log.read_text().count('"episode"') if log.exists() else 0
        os.kill(killed["pid"], signal.SIGKILL)

    log = tmp_path / "slow.json.episodes.jsonl"
    killer = threading.Thread(target=kill_one_mid_episode, daemon=True)  # never holds up the exit
    killer.start()
    results = evaluate(problem, slow, json_path=tmp_path / "slow.json", progress=False, runner=runner)
    killer.join()
    assert killed, "no Ray worker started within 600 s"
    assert killed["logged_before"] == 0  # the kill came before any episode had finished
    with pytest.raises(ProcessLookupError):
        os.kill(killed["pid"], 0)  # that process is gone
    assert determined(results) == expected  # its episode ran again, from the start, to the same result
    seeds = [json.loads(line)["episode"]["seed"] for line in log.read_text().splitlines()[1:]]
    assert sorted(seeds) == [0, 1, 2, 3]  # none lost, none counted twice


def test_an_episode_that_raises_is_reported_with_its_seed_and_the_others_finish(cluster, problem, tmp_path,
                                                                                 capsys, one_thread):
    class FailsOnSeed2(voila.WorldModel):
        """The simulator, but its reading of the start state of episode seed 2 raises."""

        def __init__(self, inner):
            self.inner = inner
            self.state_dim, self.num_actions, self.obs_shape = inner.state_dim, inner.num_actions, inner.obs_shape

        def sample_next_states(self, states, actions, generator=None):
            return self.inner.sample_next_states(states, actions, generator=generator)

        def sample_observations(self, states, actions, generator=None):
            if generator is not None and generator.initial_seed() == 2 + 3:  # o_0 of seed 2 (initial_observation)
                raise RuntimeError("the simulator broke on this state")
            return self.inner.sample_observations(states, actions, generator=generator)

        def log_likelihood(self, next_states, actions, observations):
            return self.inner.log_likelihood(next_states, actions, observations)

    broken = dataclasses.replace(problem, simulator=FailsOnSeed2(problem.simulator))
    path = tmp_path / "broken.json"
    with pytest.raises(EpisodesFailed, match=r"1 episode\(s\) failed \(seeds 2;") as failed:
        evaluate(broken, config(), json_path=path, progress=False, runner=RayEpisodes())
    assert "RuntimeError: the simulator broke on this state" in failed.value.failures[2]
    assert "episode seed 2 (floor-positioning, vopp) failed on worker pid" in capsys.readouterr().err
    seeds = [json.loads(line)["episode"]["seed"] for line in (tmp_path / "broken.json.episodes.jsonl").read_text()
             .splitlines()[1:]]
    assert sorted(seeds) == [0, 1] and not path.exists()  # the others logged; no summary of a partial run


def test_an_interrupted_ray_sweep_resumes_with_the_missing_episodes(cluster, problem, tmp_path, one_thread):
    base = config(episodes=2, seed=5)
    axes = [Axis("config", "lam", (1.0, 2.0))]
    reference = run_sweep(problem, base, axes, tmp_path / "local", progress=False)
    logged = []

    def interrupt_after_two(cell, i, episode):
        logged.append((cell, i))
        if len(logged) == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(problem, base, axes, tmp_path / "ray", runner=RayEpisodes(), progress=False,
                  on_episode=interrupt_after_two)
    assert not (tmp_path / "ray" / "sweep.json").exists()
    logged.clear()
    resumed = run_sweep(problem, base, axes, tmp_path / "ray", runner=RayEpisodes(), progress=False,
                        on_episode=lambda cell, i, e: logged.append((cell, i)))
    assert len(logged) == 3  # 4 episodes in all, 1 logged before the interruption
    for ours, theirs in zip(resumed["cells"], reference["cells"]):
        assert ours["labels"] == theirs["labels"]
        assert ours["discounted_return_mean"] == theirs["discounted_return_mean"]
    table = (tmp_path / "ray" / "sweep.md").read_text()
    assert "| lam |" in table and "| 2.0 | 2 |" in table


def test_sharded_collection_is_the_same_on_ray_as_here(cluster, problem, tmp_path):
    from voila.cluster import collect_shards_on_ray
    from voila.learning.data import collect_sharded, load_dataset

    here = collect_sharded(problem, 900, tmp_path / "here", seed=4, shards=3, num_envs=32)
    there = collect_sharded(problem, 900, tmp_path / "ray", seed=4, shards=3, num_envs=32,
                            map_shards=collect_shards_on_ray)
    loaded = load_dataset(tmp_path / "ray")
    assert loaded.header["shards"] == 3 and loaded.header["num_transitions"] == 900
    for field in ("states", "actions", "next_states", "observations", "episodes", "steps", "terminated"):
        assert torch.equal(getattr(here, field), getattr(loaded, field)), field
    assert not (tmp_path / "ray" / "shards").exists()  # the shard files are merged and removed
    assert there.header["num_episodes"] == here.header["num_episodes"]


def test_an_unreachable_address_fails_in_seconds_naming_it(capsys):
    start = time.monotonic()
    code = main(["evaluate", "floor-positioning", "--episodes", "1", "--ray", "127.0.0.1:9"])
    assert code == 2 and time.monotonic() - start < 10
    assert "--ray 127.0.0.1:9: cannot reach the Ray head at 127.0.0.1:9" in capsys.readouterr().err


def test_ray_options_without_ray_installed_say_how_to_install(monkeypatch, capsys):
    monkeypatch.setitem(__import__("sys").modules, "ray", None)  # `import ray` now raises ImportError
    code = main(["evaluate", "floor-positioning", "--episodes", "1", "--ray"])
    assert code == 2 and "pip install -e '.[ray]'" in capsys.readouterr().err


def test_experiment_on_ray_gives_the_local_experiment_s_evaluations(cluster, tmp_path, one_thread):
    import shutil

    from voila.experiments.pipeline import ExperimentConfig, run_experiment

    tiny = json.dumps({name: {"width": 32, "num_layers": 2, "steps": 40, "batch_size": 64, "warmup_steps": 5}
                       for name in ["transition_diffusion", "transition_distilled", "observation_mean",
                                    "observation_diffusion", "observation_distilled", "likelihood"]}
                      | {"distill_ode_steps": 3, "distill_targets_per_row": 1})
    cfg = ExperimentConfig(transitions=2000, episodes=1, variant_episodes=1, num_particles=100, planner="greedy",
                           planning_time_s=0.01, train_override=tiny,  # greedy: seeded, and blind to the clock
                           figures=False)  # test_experiment.py draws them
    local = run_experiment(cfg, tmp_path / "local")
    shutil.copytree(tmp_path / "local" / "data", tmp_path / "ray" / "data")  # the same data and model:
    shutil.copytree(tmp_path / "local" / "model", tmp_path / "ray" / "model")  # only the evaluations run
    on_ray = run_experiment(cfg, tmp_path / "ray", runner=RayEpisodes())
    untimed = lambda r: {k: v for k, v in r.items() if k not in ("planning_time_per_step_mean", "config")}  # noqa: E731
    for model in ("learned", "true_model"):
        assert untimed(on_ray["splits"]["default"][model]) == untimed(local["splits"]["default"][model])
        assert untimed(on_ray["variants"]["swapped goals"][model]) == untimed(local["variants"]["swapped goals"][model])
    assert (tmp_path / "ray" / "results.md").read_text().split("\n")[0] == "floor-positioning"
    assert not list((tmp_path / "ray").glob("*.png")) and not list((tmp_path / "local").glob("*.png"))
