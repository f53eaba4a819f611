"""VTS: Z and P learn a toy sensor, PFT-DPW's widening bounds, Tiger decisions, exact resume,
FloorPositioning's sampler and heuristic, input errors, `voila evaluate --planner vts`."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest
import torch

import toy_problem
from test_vopp import LISTEN, OPEN_LEFT, OPEN_RIGHT, TigerTask, TigerWorld
from voila.agent import episode_start, initial_observation
from voila.baselines.vts import PFTDPW, VTSAgent, VTSConfig, VTSNetConfig, VTSTrainConfig, VTSTrainer
from voila.baselines.vts.training import load_networks
from voila.baselines.vts.planner import BeliefNode
from voila.envs import floor_positioning as fp
from voila.experiments.evaluate import EvaluationConfig, evaluate
from voila.learning.data import collect, save_dataset
from voila.learning.io import CorruptFileError
from voila.pomdp import Task, WorldModel
from voila.problems import REGISTRY, Problem, ProblemSpec, make

TINY = VTSNetConfig(hidden=32, z_obs_bottleneck=16, z_obs_code=16, p_obs_code=16, p_noise=16, g_encoder_out=16,
                    g_latent=8)


def tiny_config(steps: int, **fields) -> VTSTrainConfig:
    return VTSTrainConfig(zp_steps=steps, g_steps=steps, perturbed_negatives=8, proposals=4, nets=TINY, **fields)


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    yield


# --- a 1-D sensor: o = s + N(0, 0.02^2), s ~ U[0, 1] --------------------------------------------
LINE_SD = 0.02


class LineWorld(WorldModel):
    state_dim, obs_shape, num_actions = 1, (1,), 1

    def sample_next_states(self, states, actions, generator=None):
        return states.clone()

    def sample_observations(self, next_states, actions, generator=None):
        return next_states + LINE_SD * torch.randn(next_states.shape, generator=generator, dtype=next_states.dtype)

    def log_likelihood(self, next_states, actions, observations):
        return -0.5 * (((observations - next_states) / LINE_SD) ** 2).sum(1)


class LineTask(Task):
    discount, max_steps, num_actions = 0.9, 5, 1

    def sample_initial_states(self, n, generator=None, device=None):
        return torch.rand(n, 1, generator=generator)

    def reward(self, states, actions, next_states):
        return torch.zeros(states.shape[0])

    def is_terminal(self, next_states):
        return torch.zeros(next_states.shape[0], dtype=torch.bool)


def line_problem() -> Problem:
    spec = ProblemSpec(name="vts-line", env_id="voila/VTSLine-v0", make_world=LineWorld, make_task=LineTask,
                       state_kinds=("continuous",), null_action=0, plot_dims=(0, 0),
                       vts_training_states=lambda network, step, n, g: torch.rand(n, 1, generator=g, dtype=torch.float64))
    return Problem(spec=spec, task=LineTask(), simulator=LineWorld(), true_model=LineWorld(), split="default")


def test_z_ranks_the_true_state_first_and_p_proposes_near_it(tmp_path):
    config = VTSTrainConfig(zp_steps=300, g_steps=0, perturbed_negatives=20, proposals=2, nets=TINY)
    trainer = VTSTrainer(line_problem(), config, tmp_path / "line", progress=False)
    trainer.train()
    g = torch.Generator().manual_seed(123)
    tests, candidates = 200, 10
    states = torch.rand(tests, candidates, 1, generator=g, dtype=torch.float64)  # the truth first, then 9 others
    observations = LineWorld().sample_observations(states[:, 0], None, generator=g).float()
    with torch.no_grad():
        logits = trainer.Z.logits(states.reshape(-1, 1).float(), observations.repeat_interleave(candidates, 0))
        ranked_first = (logits.reshape(tests, candidates).argmax(1) == 0).float().mean()
        proposals = torch.stack([trainer.P.sample(o, 20, g) for o in observations])  # [tests, 20, 1]
    assert ranked_first > 0.5  # chance: 0.1
    assert (proposals - states[:, :1].float()).abs().mean() < 0.1  # uniform guesses: 0.33


# --- PFT-DPW ------------------------------------------------------------------------------------
class ExactObservations:
    """A world's own sensor as Z (its likelihood) and G (its sampler), observed with ``action``."""

    def __init__(self, world: WorldModel, action: int):
        self.world, self.action = world, action

    def log_z(self, states, observation):
        actions = torch.full((states.shape[0],), self.action)
        return self.world.log_likelihood(states, actions, observation.expand(states.shape[0], -1))

    def sample_observation(self, state, generator):
        return self.world.sample_observations(state, torch.tensor([self.action]), generator=generator)[0]


def test_widening_bounds_hold_at_every_node():
    problem = make("floor-positioning")
    config = VTSConfig(simulations=300)
    planner = PFTDPW(problem.task, problem.true_model, ExactObservations(problem.true_model, fp.STAY),
                     fp.vts_rollout_value, [a for a in range(9) if a != fp.STAY], config, seed=3)
    b0 = problem.task.sample_initial_states(100, generator=torch.Generator().manual_seed(0)).double()
    action, info = planner.plan(b0, torch.ones(100))
    assert action != fp.STAY and info["simulations"] == 300 == planner.root.visits
    nodes = list(planner.belief_nodes())
    assert info["tree_nodes"] == len(nodes) == 301  # one new belief node per simulation
    checked = 0
    for node, k, alpha, children in (
            [(b, config.k_action, config.alpha_action, b.actions) for b in nodes]
            + [(a, config.k_observation, config.alpha_observation, a.children) for b in nodes for a in b.actions]):
        n = node.visits
        if n == 0:
            assert len(children) == 0
            continue
        # a child is added on a visit while |C| <= k N^alpha, N counting the visits before it
        assert math.floor(k * (n - 1) ** alpha) + 1 >= len(children) >= min(n, math.floor(k * (n - 1) ** alpha))
        checked += n > 1
    assert checked > 20
    assert info["max_depth"] >= 2 and info["action_nodes"] == sum(len(b.actions) for b in nodes)


def tiger_rollout(task, state, particles, weights) -> float:
    return 0.0


@pytest.mark.parametrize(("p_left", "optimal"), [(0.5, LISTEN), (0.995, OPEN_RIGHT), (0.005, OPEN_LEFT)])
def test_tiger_listens_when_unsure_and_opens_the_safe_door_when_sure(p_left, optimal):
    """With Tiger's exact sensor as Z and G: listening is worth far more than a door at 0.5, and
    at 0.995 the safe door (9.45) beats listening first (at most -1 + 0.95 * 10 = 8.5)."""
    particles = torch.tensor([[0.0, 0.0]] * 50 + [[1.0, 0.0]] * 50)  # tiger left x 50, tiger right x 50
    weights = torch.tensor([p_left] * 50 + [1 - p_left] * 50)
    planner = PFTDPW(TigerTask(), TigerWorld(), ExactObservations(TigerWorld(), LISTEN), tiger_rollout,
                     [LISTEN, OPEN_LEFT, OPEN_RIGHT], VTSConfig(simulations=1000, ended_particles="masked"), seed=0)
    action, info = planner.plan(particles, weights)
    assert action == optimal, info
    opened = [a for a in planner.root.actions if a.action != LISTEN]  # a door ends the episode: terminal children
    assert opened and all(child.terminal and alive == 0 for a in opened for child, _, alive in a.children)


def test_the_reference_mode_keeps_particles_whose_episode_ended():
    particles = torch.tensor([[0.0, 0.0]] * 50 + [[1.0, 0.0]] * 50)
    planner = PFTDPW(TigerTask(), TigerWorld(), ExactObservations(TigerWorld(), LISTEN), tiger_rollout,
                     [LISTEN, OPEN_LEFT, OPEN_RIGHT], VTSConfig(simulations=50), seed=0)
    root = BeliefNode(particles, torch.full((100,), 0.01), terminal=False, depth=0)
    child, reward, alive = planner.expand(root, OPEN_LEFT)  # every particle's episode ends here
    assert not child.terminal and alive == 1.0 and child.particles.shape == (100, 2)
    masked = PFTDPW(TigerTask(), TigerWorld(), ExactObservations(TigerWorld(), LISTEN), tiger_rollout,
                    [LISTEN, OPEN_LEFT, OPEN_RIGHT], VTSConfig(simulations=50, ended_particles="masked"), seed=0)
    child_masked, reward_masked, alive_masked = masked.expand(root, OPEN_LEFT)
    assert child_masked.terminal and alive_masked == 0.0 and reward_masked == pytest.approx(reward)
    with pytest.raises(ValueError, match="ended_particles"):
        VTSConfig(ended_particles="sometimes")


# --- training: resume, errors ---------------------------------------------------------------------
def _weights(trainer: VTSTrainer) -> dict[str, torch.Tensor]:
    return {f"{name}.{k}": v for name, net in (("Z", trainer.Z), ("P", trainer.P), ("G", trainer.G))
            for k, v in net.state_dict().items()}


class Crash(RuntimeError):
    pass


def test_an_interrupted_run_resumes_to_the_weights_of_an_uninterrupted_one(tmp_path):
    problem, config = make("floor-positioning"), tiny_config(6)
    whole = VTSTrainer(problem, config, tmp_path / "whole", checkpoint_every=4, progress=False)
    whole.train()
    interrupted = VTSTrainer(problem, config, tmp_path / "cut", checkpoint_every=4, progress=False)
    g_step = interrupted.g_step

    def crash_at_step_10(states, observations):
        if interrupted.step == 10:
            raise Crash
        return g_step(states, observations)

    interrupted.g_step = crash_at_step_10
    with pytest.raises(Crash):
        interrupted.train()  # checkpoints at 4, 6 (end of Z and P), 8
    resumed = VTSTrainer(problem, config, tmp_path / "cut", checkpoint_every=4, progress=False)
    assert resumed.step == 8
    resumed.train()
    assert resumed.step == whole.step == 12
    expected, got = _weights(whole), _weights(resumed)
    assert expected.keys() == got.keys() and all(torch.equal(expected[k], got[k]) for k in expected)
    nets, header = load_networks(tmp_path / "cut")
    assert header["regime"] == "reference" and header["problem"] == "floor-positioning" and header["step"] == 12
    assert torch.equal(nets.G.decoder[0].weight, whole.G.decoder[0].weight)
    with pytest.raises(ValueError, match="another config"):
        VTSTrainer(problem, tiny_config(7), tmp_path / "cut", progress=False)


def test_bad_inputs_are_clear_errors(tmp_path, capsys):
    from voila.cli import main

    problem = make("floor-positioning")
    with pytest.raises(ValueError, match="unknown VTS training regime 'bogus'; regimes: reference, data"):
        VTSTrainConfig(regime="bogus")
    assert main(["baseline", "vts", "floor-positioning", "--regime", "bogus", "--out", str(tmp_path / "x")]) == 2
    assert "invalid choice: 'bogus'" in capsys.readouterr().err
    data_config = tiny_config(2, regime="data")
    with pytest.raises(ValueError, match="--data DIR"):
        VTSTrainer(problem, data_config, tmp_path / "run", progress=False)
    with pytest.raises(FileNotFoundError, match="no dataset directory .*voila collect floor-positioning"):
        VTSTrainer(problem, data_config, tmp_path / "run", data_dir=tmp_path / "missing", progress=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no dataset at"):
        VTSTrainer(problem, data_config, tmp_path / "run", data_dir=tmp_path / "empty", progress=False)
    corridor = toy_problem.CorridorWorld(), toy_problem.CorridorTask()
    save_dataset(collect(*corridor, 40, num_envs=4, problem=toy_problem.NAME), tmp_path / "corridor")
    with pytest.raises(ValueError, match="collected on 'toy-corridor', not 'floor-positioning'"):
        VTSTrainer(problem, data_config, tmp_path / "run", data_dir=tmp_path / "corridor", progress=False)
    (tmp_path / "corridor" / "dataset.safetensors").write_bytes(b"not a dataset")
    with pytest.raises(CorruptFileError, match="damaged"):
        VTSTrainer(problem, data_config, tmp_path / "run", data_dir=tmp_path / "corridor", progress=False)
    toy = Problem(spec=toy_problem.SPEC, task=corridor[1], simulator=corridor[0], true_model=corridor[0], split="default")
    with pytest.raises(ValueError, match="no ProblemSpec.vts_training_states"):
        VTSTrainer(toy, tiny_config(2), tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()

    fp_data = tmp_path / "fp-data"  # the data regime, and an agent of it
    save_dataset(collect(problem.simulator, problem.task, 200, num_envs=4, problem=problem.name), fp_data)
    VTSTrainer(problem, data_config, tmp_path / "run", data_dir=fp_data, progress=False).train()
    agent = VTSAgent.load(tmp_path / "run")
    without_rollout = dataclasses.replace(problem, spec=dataclasses.replace(problem.spec, vts_rollout_value=None))
    with pytest.raises(ValueError, match="no ProblemSpec.vts_rollout_value"):
        agent.episodes(without_rollout)
    with pytest.raises(ValueError, match="unknown VTS options \\['simulation'\\]; known: .*simulations"):
        agent.episodes(problem, options={"simulation": 3})
    with pytest.raises(ValueError, match="unknown VTS filter 'exact'"):
        agent.episodes(problem, options={"filter": "exact"})
    with pytest.raises(FileNotFoundError, match="holds no VTS checkpoint"):
        VTSAgent.load(tmp_path)
    VTSTrainer(problem, tiny_config(5), tmp_path / "unfinished", progress=False).train(until=3)
    with pytest.raises(ValueError, match="stopped at step 3 of 10"):
        VTSAgent.load(tmp_path / "unfinished")
    weights = tmp_path / "run" / f"{json.loads((tmp_path / 'run' / 'latest.json').read_text())['checkpoint']}.safetensors"
    weights.write_bytes(weights.read_bytes()[:-8] + bytes(255 - b for b in weights.read_bytes()[-8:]))
    with pytest.raises(CorruptFileError, match="damaged or altered"):
        VTSAgent.load(tmp_path / "run")


# --- FloorPositioning's VTS parts --------------------------------------------------------------
def test_floor_positioning_sampler_and_rollout_follow_the_reference():
    g = torch.Generator().manual_seed(0)
    states = fp.vts_training_states("discriminator", 0, 20_000, g)
    x, y = states[:, 0], states[:, 1]
    in_bands = sum(((y >= lo) & (y <= hi)).float() for lo, hi in fp.VTS_WALL_BANDS).clamp(max=1)
    assert 0 <= x.min() and x.max() <= 2 and abs(in_bands.mean() - (0.5 + 0.5 * 0.4)) < 0.02
    early = torch.cat([fp.vts_training_states("generator", 0, 3, g) for _ in range(500)])
    assert torch.equal(early[0::3], early[1::3])  # one state per batch
    assert not (((early[:, 1] <= 0.1) | ((early[:, 1] >= 0.4) & (early[:, 1] <= 0.6)) | (early[:, 1] >= 0.9)).any())
    late = torch.cat([fp.vts_training_states("generator", fp.VTS_GENERATOR_WALL_STEP, 1, g) for _ in range(2000)])
    near_walls = (late[:, 1] < 0.1) | (late[:, 1] > 0.9) | ((late[:, 1] > 0.4) & (late[:, 1] < 0.6))
    assert abs(near_walls.float().mean() - (4 / 8 + 1 / 8 * 0.4)) < 0.04
    task = fp.FloorPositioningTask()
    state = torch.tensor([1.52, 0.25], dtype=torch.float64)  # 0.48 m from the lower floor's goal: k = 9 steps
    steps_value = -(1 - 0.99**9) / (1 - 0.99)
    lower, upper = torch.tensor([[1.0, 0.3]] * 4), torch.tensor([[1.0, 0.7]] * 4)
    assert fp.vts_rollout_value(task, state, lower, torch.full((4,), 0.25)) == pytest.approx(steps_value + 0.99**9 * 100)
    mixed = torch.cat([lower[:2], upper[:2]])
    assert fp.vts_rollout_value(task, state, mixed, torch.full((4,), 0.25)) == pytest.approx(steps_value)


# --- the agent --------------------------------------------------------------------------------
def test_voila_evaluate_runs_the_vts_agent_on_the_planners_seeds(tmp_path, monkeypatch, capsys):
    from voila.cli import main

    run = tmp_path / "vts"
    args = ["baseline", "vts", "floor-positioning", "--regime", "reference", "--out", str(run), "--steps", "3",
            "--no-progress"]
    assert main(args) == 0  # the reference's network sizes: three steps of Z and P take about a second
    problem = make("floor-positioning")
    agent = VTSAgent.load(run)
    result = agent.with_options({"simulations": 5}).run_episode(problem, seed=4, max_steps=4)
    start, _ = episode_start(problem, 4)
    assert result.steps[0].state == start[0].tolist()
    assert result.initial_observation == initial_observation(problem, start, 4)[0].tolist()
    assert [s.planner_info["simulations"] for s in result.steps] == [5] * 4
    assert [s.belief["proposals"] for s in result.steps] == [30, 0, 0, 21]  # floor(30 * 0.9^t) at t = 0, 3
    assert [s.belief["resampled"] for s in result.steps] == [True, False, False, True]
    sir = agent.episodes(problem, options={"simulations": 5, "filter": "sir"})(4)
    assert all(s.belief["resampled"] and s.belief["ess"] == pytest.approx(100) for s in sir.steps[:3])

    short = dataclasses.replace(problem.spec, make_task=lambda **options: fp.FloorPositioningTask(**{"max_steps": 20, **options}))
    monkeypatch.setitem(REGISTRY, "floor-positioning", short)  # 20-step episodes: the test's time
    out = tmp_path / "eval.json"
    args = ["evaluate", "floor-positioning", "--planner", "vts", "--model", str(run), "--episodes", "1",
            "--planning-time", "0.05", "--json", str(out)]
    assert main(args) == 0
    summary = json.loads(out.read_text())
    assert summary["episodes"] == 1 and summary["per_episode"][0]["seed"] == 0
    assert summary["config"]["planner"] == "vts" and summary["config"]["planning_time_s"] == 0.05
    assert 0.05 <= summary["planning_time_per_step_mean"] < 0.5

    assert main([*args, "--particles", "300"]) == 2  # VOiLA's belief size: the agent's filter has its own
    assert "--planner-option num_particles=100" in capsys.readouterr().err
    (run / "agent.json").write_text(json.dumps({"simulations": 2, "filter": "sir"}))  # how the agent acts
    assert main(args) == 2  # another agent: the log of the first run is not resumed
    assert "logs episodes of another run (its model_fingerprint differ" in capsys.readouterr().err
    assert main([*args[:-1], str(tmp_path / "fixed.json")]) == 0
    fixed = json.loads((tmp_path / "fixed.json").read_text())
    assert fixed["planning_time_per_step_mean"] < 0.05  # two simulations a step, whatever the time budget
    assert fixed["config"]["model_fingerprint"] != summary["config"]["model_fingerprint"]
    (run / "agent.json").write_text(json.dumps({"simulation": 2}))
    with pytest.raises(ValueError, match="agent.json: unknown VTS options"):
        VTSAgent.load(run)
    (run / "agent.json").unlink()
    config = EvaluationConfig(planner="vts", model=str(run), episodes=1, planning_time_s=5.0,
                              planner_options=(("simulations", 2),))  # the Python API's way to the same options
    assert evaluate(make("floor-positioning"), config, progress=False)["planning_time_per_step_mean"] < 0.05


def test_bfloat16_training_steps_follow_the_float32_ones(tmp_path):
    problem = make("floor-positioning")
    losses = {}
    for amp in (False, True):
        trainer = VTSTrainer(problem, tiny_config(30, amp=amp), tmp_path / f"amp{amp}", progress=False)
        losses[amp] = trainer.train()
    for name in ("Z", "P", "G"):  # same seeds, same pairs: the last losses agree to bfloat16's precision
        assert losses[True][name] == pytest.approx(losses[False][name], rel=0.1, abs=0.05), (name, losses)
