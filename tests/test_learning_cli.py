"""`voila collect`, `voila train`, `voila assess`, `voila bench samplers` end to end on tiny sizes."""

import json

import pytest

from voila.cli import main

TINY = {
    k: {"width": 32, "num_layers": 2, "steps": 40, "batch_size": 64, "warmup_steps": 5}
    for k in ("transition_diffusion", "transition_distilled", "observation_mean", "observation_diffusion",
              "observation_distilled")
} | {"likelihood": {"width": 32, "num_layers": 2, "steps": 20, "batch_size": 32, "warmup_steps": 5},
     "distill_ode_steps": 3, "distill_targets_per_row": 1}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    assert main(["collect", "floor-positioning", "--transitions", "3000", "--seed", "2", "--out", str(root / "d")]) == 0
    assert main(["train", "floor-positioning", "--data", str(root / "d"), "--out", str(root / "m"),
                 "--override", json.dumps(TINY)]) == 0
    return root


def test_collect_prints_header(trained, capsys):
    assert main(["collect", "floor-positioning", "--transitions", "500", "--out", str(trained / "d2")]) == 0
    out = capsys.readouterr().out
    header = json.loads(out[: out.rindex("}") + 1])
    assert header["num_transitions"] == 500 and header["policy"] == "uniform" and "collection_time_s" in header


def test_train_rejects_mismatches(trained, capsys):
    assert main(["train", "floor-positioning", "--data", str(trained / "d"), "--out", str(trained / "m"),
                 "--profile", "paper"]) == 2
    assert "another config" in capsys.readouterr().err
    assert main(["train", "floor-positioning", "--data", str(trained / "d"), "--out", str(trained / "x"),
                 "--override", '{"likelihood": {"depth": 3}}']) == 2
    assert "unknown option" in capsys.readouterr().err
    assert main(["train", "floor-positioning", "--data", str(trained / "nothing"), "--out", str(trained / "x")]) == 2


def test_assess_and_bench_write_json(trained):
    path = trained / "assess.json"
    assert main(["assess", str(trained / "m"), "--conditions", "10", "--samples", "8", "--ode-steps", "1,3",
                 "--candidates", "8", "--json", str(path)]) == 0
    rep = json.loads(path.read_text())
    for kind in ("transition", "observation"):
        r = rep[kind]
        assert set(r["diffusion_by_ode_steps"]) == {"1", "3"}
        assert {"simulator_floor", "distilled_float32", "distilled_bfloat16", "ode_steps_needed"} <= set(r)
    assert set(rep["likelihood"]["shuffled"]["learned_float32"]) == {"top1", "auc"}
    assert rep["transition_support"]["out_of_support"]["0.05"]["simulator"] == 0.0
    assert rep["likelihood"]["shuffled"]["exact"]["top1"] > 0.8
    bench = trained / "bench.json"
    assert main(["bench", "samplers", str(trained / "m"), "--batch-sizes", "256,1024", "--ode-steps", "3",
                 "--repeats", "6", "--json", str(bench)]) == 0
    b = json.loads(bench.read_text())
    for k in ("transition_distilled_samples_per_s", "transition_diffusion_samples_per_s", "transition_speedup",
              "observation_distilled_samples_per_s", "observation_diffusion_samples_per_s", "observation_speedup",
              "ode_steps", "batch_size", "transition_distilled_samples_per_s_bfloat16"):
        assert k in b
    assert b["ode_steps"] == 3 and b["batch_size"] == 1024


def test_bench_untrained_paper_sizes(tmp_path):
    path = tmp_path / "b.json"
    assert main(["bench", "samplers", "--problem", "floor-positioning", "--profile", "fast", "--batch-sizes", "256",
                 "--ode-steps", "2", "--repeats", "2", "--json", str(path)]) == 0
    b = json.loads(path.read_text())
    assert b["untrained"] and b["networks"]["transition_distilled"]["width"] == 256
    assert main(["bench", "samplers"]) == 2

def test_evaluate_plans_with_a_bfloat16_learned_model(trained, capsys):
    path = trained / "eval_bf16.json"
    assert main(["evaluate", "floor-positioning", "--planner", "vopp", "--model", str(trained / "m"),
                 "--model-dtype", "bfloat16", "--episodes", "1", "--simulations", "128", "--planner-option", "max_depth=3", "--particles", "200",
                 "--json", str(path)]) == 0
    rep = json.loads(path.read_text())
    assert rep["config"]["model_dtype"] == "bfloat16" and rep["episodes"] == 1
    capsys.readouterr()
    assert main(["evaluate", "floor-positioning", "--model", "true", "--model-dtype", "bfloat16", "--episodes", "1"]) == 2
    assert "learned models only" in capsys.readouterr().err
    assert main(["evaluate", "legged-navigation", "--model", str(trained / "m"), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "trained on 'floor-positioning', not 'legged-navigation'" in err and "voila train legged-navigation" in err


def test_evaluate_plans_with_a_learned_model_in_worker_processes(trained):
    from voila.planning import parallel

    path = trained / "eval_w2.json"
    try:
        assert main(["evaluate", "floor-positioning", "--planner", "vopp", "--model", str(trained / "m"),
                     "--workers", "2", "--episodes", "1", "--simulations", "128", "--planner-option", "max_depth=3", "--particles", "200",
                     "--json", str(path)]) == 0
    finally:
        parallel.shutdown_workers()
    rep = json.loads(path.read_text())
    assert rep["config"]["workers"] == 2 and rep["episodes"] == 1 and rep["per_episode"][0]["steps"] >= 1
