import dataclasses
import json
import subprocess
import sys

import pytest
import torch

import voila
from voila.agent import summarize
from voila.cli import main
from voila.experiments.evaluate import EvaluationConfig, evaluate


@pytest.fixture(scope="module")
def problem():
    return voila.make("floor-positioning")


def test_run_episode_with_a_known_floor_reaches_the_goal(problem):
    """Greedy look-ahead suffices once the belief knows the floor: the loop must deliver it."""
    start = torch.tensor([1.0, 0.3])
    particles = start + 0.01 * torch.randn(500, 2, generator=torch.Generator().manual_seed(0))
    belief = voila.ParticleBelief(particles)
    planner = voila.GreedyPlanner(problem.task, problem.true_model)
    result = voila.run_episode(problem, planner, problem.true_model, belief, planning_time_s=0.01,
                               initial_state=start, seed=3, record_particles=True)
    assert result.success
    assert result.steps[-1].terminal and result.steps[-1].reward == 100.0
    assert not any(s.terminal for s in result.steps[:-1])
    # totals agree with the records
    rewards = [s.reward for s in result.steps]
    assert result.discounted_return == pytest.approx(sum(r * 0.99**t for t, r in enumerate(rewards)))
    assert result.undiscounted_return == pytest.approx(sum(rewards))
    assert 19 <= result.num_steps <= 21  # 19 moves is the shortest path from (1.0, 0.3)
    # each record chains: next_state of t is the state of t + 1; the action moved the robot right
    for a, b in zip(result.steps, result.steps[1:]):
        assert a.next_state == b.state
    assert all(s.action in (2, 5, 8) for s in result.steps)
    assert len(result.steps[0].particles) == 500 and "ess" in result.steps[0].belief


def test_each_step_records_how_far_the_belief_it_planned_from_was_from_the_robot(problem):
    """belief_error of step t is |mean of b_t - s_t| (the belief handed to the planner, the state
    the action was taken in); the totals carry the last one and the summary its median."""
    seen = []

    class Remember(voila.Planner):
        def plan(self, belief, time_budget_s):
            seen.append(belief.mean().clone())
            return 4, {"time_s": 0.0}

    result = voila.run_episode(problem, Remember(), problem.true_model, problem.initial_belief(300), seed=1,
                               max_steps=5)
    for record, mean in zip(result.steps, seen, strict=True):
        assert record.belief_error == pytest.approx((mean.double() - torch.tensor(record.state)).abs().tolist(),
                                                    abs=1e-5)
    assert result.totals()["last_belief_error"] == result.steps[-1].belief_error
    rows = [{**result.totals(), "last_belief_error": e} for e in ([1.0, 4.0], [3.0, 0.0], [2.0, 9.0], None)]
    assert summarize(rows)["last_belief_error_median"] == [2.0, 4.0]  # episodes without a belief left out


def test_belief_error_takes_the_circular_mean_of_angles():
    """Particles at +-(pi - 0.1) average to pi on the circle, not to 0: a true heading of pi is 0
    away, one of -(pi - 0.3) is 0.3 away (across the wrap); a continuous dimension uses the
    weighted mean."""
    import math

    particles = torch.tensor([[math.pi - 0.1, 1.0], [-(math.pi - 0.1), 3.0]], dtype=torch.float64)
    even = voila.ParticleBelief(particles, state_kinds=("angle", "continuous"))
    assert even.error(torch.tensor([math.pi, 0.0], dtype=torch.float64)).tolist() == pytest.approx([0.0, 2.0], abs=1e-9)
    assert even.error(torch.tensor([-(math.pi - 0.3), 2.0], dtype=torch.float64)).tolist() == pytest.approx([0.3, 0.0], abs=1e-9)
    weighted = voila.ParticleBelief(particles, torch.tensor([0.75, 0.25], dtype=torch.float64).log(),
                                    state_kinds=("angle", "continuous"))
    assert weighted.error(torch.tensor([0.0, 0.0])).tolist()[1] == pytest.approx(1.5)
    for bad, got in ((torch.zeros(3), r"\[3\]"), (torch.tensor([math.nan, 0.0]), r"\[2\]"), ([0.0, 0.0], "list")):
        with pytest.raises(ValueError, match=rf"a finite tensor \[2\].*got {got}"):
            weighted.error(bad)


def test_run_episode_stops_at_the_step_limit(problem):
    class Stay(voila.Planner):
        def plan(self, belief, time_budget_s):
            return 4, {"time_s": 0.0}

    result = voila.run_episode(problem, Stay(), problem.true_model, problem.initial_belief(100), seed=0)
    assert result.num_steps == 200 and not result.success
    assert result.discounted_return == pytest.approx(-(1 - 0.99**200) / 0.01)


def test_evaluate_writes_summary_and_resumes(tmp_path, problem):
    path = tmp_path / "eval.json"
    config = EvaluationConfig(planner="greedy", episodes=3, planning_time_s=0.01, num_particles=200)
    calls = []
    first = evaluate(problem, config, json_path=path, progress=False, on_episode=lambda i, e: calls.append(i))
    assert calls == [0, 1, 2]
    saved = json.loads(path.read_text())
    for key in ["episodes", "success_rate", "discounted_return_mean", "discounted_return_se", "steps_mean",
                "planning_time_per_step_mean"]:
        assert key in saved
    assert saved["episodes"] == 3 and len(saved["per_episode"]) == 3
    # an interrupted run (one finished episode in the log) resumes with the missing ones only
    log = path.with_name("eval.json.episodes.jsonl")
    lines = log.read_text().splitlines()
    log.write_text("\n".join(lines[:2]) + "\n")
    path.unlink()
    calls.clear()
    resumed = evaluate(problem, config, json_path=path, progress=False, on_episode=lambda i, e: calls.append(i))
    assert calls == [1, 2]
    assert resumed["per_episode"][0] == first["per_episode"][0]
    # the same seeds give the same episodes
    assert [e["discounted_return"] for e in resumed["per_episode"]] == [e["discounted_return"] for e in first["per_episode"]]
    # a log written under other planner options (another VOPPConfig or GreedyConfig default) is not
    # resumed, nor overwritten: the error names what differs
    header, *episodes = log.read_text().splitlines()
    assert json.loads(header)["header"]["planner_options"] == {"num_samples": 1024}
    other = "\n".join([header.replace('"num_samples": 1024', '"num_samples": 64'), *episodes]) + "\n"
    log.write_text(other)
    with pytest.raises(ValueError, match="planner_options.num_samples differ"):
        evaluate(problem, config, json_path=path, progress=False)
    assert log.read_text() == other
    # nor one whose filter ran otherwise: the header holds the filter as it ran (the problem's
    # defaults under the run's options), so a changed default of the problem is caught too
    assert json.loads(header)["header"]["filter"]["static_floor"] == 0.0
    log.write_text("\n".join([header, *episodes]) + "\n")
    other_problem = dataclasses.replace(problem, spec=dataclasses.replace(problem.spec, filter_options={"static_floor": 0.1}))
    with pytest.raises(ValueError, match="filter.static_floor differ"):
        evaluate(other_problem, config, json_path=path, progress=False)
    # episodes are keyed by seed: another seed range runs the seeds the log lacks
    log.write_text("\n".join([header, *episodes]) + "\n")
    calls.clear()
    evaluate(problem, EvaluationConfig(planner="greedy", episodes=2, planning_time_s=0.01, num_particles=200, seed=2),
             json_path=path, progress=False, on_episode=lambda i, e: calls.append(i))
    assert calls == [1]


def test_cli_evaluate_prints_a_table_and_writes_json(tmp_path, capsys):
    path = tmp_path / "out.json"
    code = main(["evaluate", "floor-positioning", "--planner", "greedy", "--episodes", "2",
                 "--planning-time", "0.01", "--particles", "200", "--json", str(path)])
    assert code == 0
    out = capsys.readouterr().out
    assert "| success rate (%) |" in out and "avg total discounted reward" in out
    assert json.loads(path.read_text())["episodes"] == 2


def test_cli_errors_name_the_problem(capsys):
    assert main(["evaluate", "no-such-problem", "--episodes", "1"]) == 2
    assert "known problems: floor-positioning" in capsys.readouterr().err
    assert main(["evaluate", "floor-positioning", "--planner", "nope", "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "--planner" in err and "'nope'" in err and all(name in err for name in ("greedy", "vopp", "rsac"))
    assert main(["evaluate", "floor-positioning", "--model", "/no/such/dir", "--episodes", "1"]) == 2
    assert "--model must be 'true'" in capsys.readouterr().err


def test_console_script_lists_envs():
    out = subprocess.run([sys.executable, "-m", "voila.cli", "envs"], capture_output=True, text=True, check=True).stdout
    assert "floor-positioning\tvoila/FloorPositioning-v0" in out


def test_model_fingerprint_is_of_the_weights_and_what_rebuilds_them(tmp_path):
    import shutil

    from voila.experiments.evaluate import model_fingerprint
    from voila.learning.io import read_json, write_json
    from voila.pretrained import ROOT

    model = tmp_path / "m"
    shutil.copytree(ROOT / "floor-positioning", model)
    before = model_fingerprint(str(model))
    meta = read_json(model / "likelihood.json")  # another training time: the same weights
    write_json(model / "likelihood.json", {**meta, "training": {**meta["training"], "train_time_s": 1.0}})
    assert model_fingerprint(str(model)) == before
    weights = bytearray((model / "likelihood.safetensors").read_bytes())
    weights[-1] ^= 1
    (model / "likelihood.safetensors").write_bytes(bytes(weights))
    assert model_fingerprint(str(model)) != before
    assert model_fingerprint("true") == "true"


def test_the_first_plan_sees_the_belief_updated_by_o0(problem):
    """b_0 has x ~ U[0.8, 1.2] (sd 0.115); o_0's left/right readings (sd 0.01) pin x down before
    the first plan, and the reading is the one the RSAC agent gets at reset."""
    from voila.agent import episode_start, initial_observation

    seen = []

    class Record(voila.Planner):
        def plan(self, belief, time_budget_s):
            seen.append(belief)
            return 4, {}

    b0 = problem.initial_belief(2000, generator=torch.Generator().manual_seed(0))
    state, _ = episode_start(problem, 9)
    result = voila.run_episode(problem, Record(), problem.true_model, b0, seed=9, max_steps=1, record_particles=True)
    assert result.initial_observation == initial_observation(problem, state, 9)[0].tolist()
    first = seen[0]
    assert float(b0.std()[0]) > 0.1 and float(first.std()[0]) < 0.02
    assert abs(float(first.mean()[0]) - float(state[0, 0])) < 0.02
    seen.clear()
    blind = voila.run_episode(problem, Record(), problem.true_model, b0, seed=9, max_steps=1, observe_start=False)
    assert blind.initial_observation is None and seen[0] is b0


def test_lambda_is_one_for_the_true_model_and_the_problems_own_for_a_learned_one(tmp_path):
    """An unset lambda resolves per model: 1 for the exact likelihood, the spec's learned_lam for a
    learned one; the log's header holds the value used; a run's own lambda wins; the spec refuses
    lambda <= 0."""
    import dataclasses

    from voila.experiments.evaluate import Evaluation, EvaluationConfig, filter_config, likelihood_temperature
    from voila.pretrained import ROOT
    from voila.problems import ProblemSpec, make

    fp = make("floor-positioning")
    tempered = dataclasses.replace(fp, spec=dataclasses.replace(fp.spec, learned_lam=2.5))
    learned = str(ROOT / "floor-positioning")
    assert likelihood_temperature(tempered, EvaluationConfig(model="true")) == 1.0
    assert likelihood_temperature(tempered, EvaluationConfig(model=learned)) == 2.5
    assert likelihood_temperature(tempered, EvaluationConfig(model=learned, lam=0.7)) == 0.7
    assert filter_config(tempered, EvaluationConfig(model=learned)).lam == 2.5
    assert filter_config(tempered, EvaluationConfig(model="true")).lam == 1.0
    run = Evaluation(tempered, EvaluationConfig(model=learned, episodes=1), tmp_path / "e.json")
    assert run.header["lam"] == 2.5 and run.config.lam == 2.5
    assert Evaluation(tempered, EvaluationConfig(episodes=1)).header["lam"] == 1.0
    assert make("target-finding").spec.learned_lam == make("legged-navigation").spec.learned_lam == 3.0
    assert fp.spec.learned_lam == 1.0
    with pytest.raises(ValueError, match="learned_lam must be > 0"):
        ProblemSpec(**{**{f.name: getattr(fp.spec, f.name) for f in dataclasses.fields(ProblemSpec)},
                       "learned_lam": 0.0})


def test_an_episode_runner_made_from_a_bare_config_plans_at_the_models_lambda(problem, monkeypatch):
    """EpisodeRunner (what component_swap.py and the Ray workers build) resolves an unset lambda as
    an evaluation does: 1 for the true model, the problem's learned_lam for a learned one."""
    from voila.experiments import evaluate as ev

    made = []
    real = ev.make_planner
    monkeypatch.setattr(ev, "make_planner", lambda *a, **kw: made.append(kw["lam"]) or real(*a, **kw))
    config = EvaluationConfig(model="true", planning_time_s=0.01, num_particles=200,
                              planner_options=(("num_parallel_sims", 64),))
    runner = ev.EpisodeRunner(ev.EpisodeSource(problem, config, problem.true_model))
    episode = runner(0)
    assert made == [1.0] and episode["seed"] == 0 and episode["steps"] >= 1


def test_the_filter_is_told_that_a_step_did_not_end_the_episode(problem, monkeypatch):
    """Every update after a step that went on conditions on the task's termination test (the goal
    on FloorPositioning), so that no weight is left on particles the step would have ended."""
    seen = []
    update = voila.ParticleBelief.update

    def spy(self, *args, terminal=None, **kwargs):
        seen.append(terminal)
        after = update(self, *args, terminal=terminal, **kwargs)
        if not after.info["resampled"]:
            assert float(after.weights[problem.task.is_terminal(after.particles)].sum()) == 0.0
        return after

    monkeypatch.setattr(voila.ParticleBelief, "update", spy)
    belief = problem.initial_belief(2000, generator=torch.Generator().manual_seed(0))
    planner = voila.GreedyPlanner(problem.task, problem.true_model)
    result = voila.run_episode(problem, planner, problem.true_model, belief, planning_time_s=0.01, seed=5, max_steps=12)
    assert len(seen) == sum(not s.terminal for s in result.steps) > 0
    assert all(t == problem.task.is_terminal for t in seen)
