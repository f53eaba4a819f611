import json

import pytest

import voila
from voila.experiments.pipeline import ExperimentConfig, run_experiment, split_episodes

TINY = json.dumps({name: {"width": 32, "num_layers": 2, "steps": 40, "batch_size": 64, "warmup_steps": 5}
                   for name in ["transition_diffusion", "transition_distilled", "observation_mean",
                                "observation_diffusion", "observation_distilled", "likelihood"]}
                  | {"distill_ode_steps": 3, "distill_targets_per_row": 1})


@pytest.mark.filterwarnings("ignore")
def test_experiment_runs_resumes_and_reports(tmp_path):
    cfg = ExperimentConfig(transitions=3000, episodes=2, variant_episodes=1, planning_time_s=0.01, planner="greedy",
                           num_particles=100, train_override=TINY)
    first = run_experiment(cfg, tmp_path)
    results = json.loads((tmp_path / "results.json").read_text())
    for model in ("learned", "true_model"):
        for key in ("success_rate", "discounted_return_mean", "discounted_return_se", "episodes"):
            assert key in results["splits"]["default"][model]
        assert results["splits"]["default"][model]["episodes"] == 2
    for key in ("num_transitions", "collection_time_s", "training_time_s"):
        assert key in results
    assert results["num_transitions"] == 3000 and results["variants"]["swapped goals"]["learned"]["episodes"] == 1
    table = (tmp_path / "results.md").read_text()
    assert "| success rate (%) |" in table and "paper recurrent SAC" in table and "swapped goals" in table
    assert (tmp_path / "results.csv").read_text().startswith("metric,")
    for figure in ("belief_evolution.png", "learning_curves.png"):
        assert (tmp_path / figure).stat().st_size > 10_000
    # interrupted during the learned-model evaluation: the summary is gone, one episode is logged
    (tmp_path / "results.json").unlink()
    (tmp_path / "eval_learned.json").unlink()
    log = tmp_path / "eval_learned.json.episodes.jsonl"
    log.write_text("\n".join(log.read_text().splitlines()[:2]) + "\n")
    second = run_experiment(cfg, tmp_path)
    untimed = lambda r: {k: v for k, v in r.items() if k != "planning_time_per_step_mean"}  # noqa: E731
    for model in ("learned", "true_model"):  # same seeds, same numbers on CPU
        assert untimed(second["splits"]["default"][model]) == untimed(first["splits"]["default"][model])
    with pytest.raises(ValueError, match="holds another dataset"):
        run_experiment(ExperimentConfig(transitions=2000, train_override=TINY), tmp_path)


def test_demo_plans_with_the_shipped_model_by_default(monkeypatch, tmp_path):
    from voila.cli import main

    seen = {}
    monkeypatch.setattr("voila.commands.demo.run_experiment", lambda cfg, out: pytest.fail("--train was not given"))
    monkeypatch.setattr("voila.commands.demo.run_shipped", lambda cfg, out: seen.update(cfg=cfg, out=out))
    assert main(["demo", "--out", str(tmp_path)]) == 0
    cfg = seen["cfg"]
    assert (cfg.problem, cfg.planner, cfg.episodes, cfg.planning_time_s) == ("floor-positioning", "vopp", 2, 0.5)
    assert seen["out"] == tmp_path


def test_demo_train_runs_the_short_pipeline_on_its_embedded_default(monkeypatch, tmp_path, capsys):
    from voila.cli import main

    seen = {}

    def fake_run(cfg, out):
        seen.update(cfg=cfg, out=out)
        return {"markdown": "| metric |"}

    monkeypatch.setattr("voila.commands.demo.run_experiment", fake_run)
    monkeypatch.setattr("voila.commands.demo.run_shipped", lambda cfg, out: pytest.fail("--train was given"))
    assert main(["demo", "--train", "--out", str(tmp_path)]) == 0
    cfg = seen["cfg"]
    assert (cfg.problem, cfg.profile, cfg.transitions, cfg.episodes, cfg.planning_time_s) == (
        "floor-positioning", "fast", 50_000, 5, 0.5)
    assert cfg.train_override == "" and cfg.variant_episodes == 0  # the fast profile as it is
    assert "voila experiment floor-positioning" in capsys.readouterr().out  # where the full run is


def test_experiment_draws_its_figures_unless_told_not_to(monkeypatch, tmp_path):
    from voila.cli import main

    seen = []
    monkeypatch.setattr("voila.commands.experiment.run_experiment",
                        lambda cfg, out, runner=None: seen.append(cfg) or {"markdown": ""})
    for extra in ([], ["--no-figures"]):
        assert main(["experiment", "floor-positioning", "--out", str(tmp_path), *extra]) == 0
    assert [cfg.figures for cfg in seen] == [True, False]


@pytest.mark.filterwarnings("ignore")
def test_demo_on_the_shipped_model_writes_its_table_figure_and_how_to_train(tmp_path, capsys):
    from voila.cli import main

    args = ["demo", "--out", str(tmp_path), "--episodes", "1", "--planning-time", "0.02", "--particles", "300",
            "--threads", "1"]
    assert main(args) == 0
    out = capsys.readouterr().out
    results = json.loads((tmp_path / "results.json").read_text())
    for model in ("learned", "true_model"):
        assert results["splits"]["default"][model]["episodes"] == 1
    from voila.pretrained import ROOT, read_manifest
    from voila.problems import DEFAULT_PROBLEM

    assert results["config"]["model_fingerprint"] == read_manifest(ROOT / DEFAULT_PROBLEM)["fingerprint"]
    assert "shipped learned model" in (tmp_path / "results.md").read_text() and "paper VOiLA" in out
    assert (tmp_path / "belief_evolution.png").stat().st_size > 10_000
    assert "voila demo --train" in out and "voila collect floor-positioning" in out and "voila train" in out


def test_episodes_per_split_default_to_the_split_s_own_count():
    import toy_problem as toy

    from voila.problems import register

    register(toy.SPEC, replace=True)
    assert split_episodes(ExperimentConfig(problem=toy.NAME), "slippery") == 1  # declared by the split
    assert split_episodes(ExperimentConfig(problem=toy.NAME), "default") == 100  # declares none
    assert split_episodes(ExperimentConfig(problem=toy.NAME, episodes=20), "slippery") == 20  # a screen
    assert split_episodes(ExperimentConfig(problem="legged-navigation"), "config3") == 50


def test_a_dataset_whose_episodes_started_elsewhere_is_not_reused(tmp_path):
    from voila.experiments.pipeline import _dataset
    from voila.learning import collect_problem, load_dataset, save_dataset

    data = collect_problem(voila.make("legged-navigation", split="train"), 600, seed=0)
    assert data.header["start_options"] == {"configs": [1, 2], "region": "free"}
    data.header["start_options"] = {"configs": [1, 2], "region": "start"}
    save_dataset(data, tmp_path)
    cfg = ExperimentConfig(problem="legged-navigation", transitions=600, seed=0)
    with pytest.raises(ValueError, match=r"episodes starting with \{'configs': \[1, 2\], 'region': 'start'\}; "
                                         r"this experiment's start with \{'configs': \[1, 2\], 'region': 'free'\}"):
        _dataset(cfg, tmp_path)
    data.header["start_options"] = {"configs": [1, 2], "region": "free"}
    save_dataset(data, tmp_path)
    assert load_dataset(tmp_path).header["start_options"] == _dataset(cfg, tmp_path).header["start_options"]
