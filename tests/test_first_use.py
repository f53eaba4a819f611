"""First use, as a new user meets it: every row of the first-use report and the bad inputs handled
before it, through the command's ``main`` in this process (the real command, ``python -m
voila.cli`` in a subprocess, where the entry point or a signal matters). A bad input ends
with exit status 2, one line naming the flag or the file and what to do, no traceback, and
nothing of the user's is lost; Ctrl-C ends with 130 and the command that resumes."""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import io
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import torch

import voila
from voila.cli import main
from voila.pretrained import ROOT

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
TINY = {k: {"width": 32, "num_layers": 2, "steps": 40, "batch_size": 64, "warmup_steps": 5}
        for k in ("transition_diffusion", "transition_distilled", "observation_mean", "observation_diffusion",
              "observation_distilled")
        } | {"likelihood": {"width": 32, "num_layers": 2, "steps": 20, "batch_size": 32, "warmup_steps": 5},
             "distill_ode_steps": 3, "distill_targets_per_row": 1}
# two greedy episodes on the true model: under a second
QUICK = ["--planner", "greedy", "--episodes", "2", "--planning-time", "0.01", "--particles", "100", "--threads", "1"]


def voila_cli(*args, timeout: float = 120) -> subprocess.CompletedProcess:
    """The real command, ``python -m voila.cli ARGS``, in a subprocess."""
    return subprocess.run([sys.executable, "-m", "voila.cli", *map(str, args)], capture_output=True, text=True,
                          env=ENV, timeout=timeout)


def voila_main(*args) -> subprocess.CompletedProcess:
    """``voila ARGS`` in this process, through :func:`voila.cli.main` (what the console script and
    ``python -m voila.cli`` call) with its output captured: the command without the 2 s start-up
    of a fresh interpreter. An exception ``main`` lets through fails the test."""
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = main([str(arg) for arg in args])
    return subprocess.CompletedProcess(["voila", *map(str, args)], code, stdout.getvalue(), stderr.getvalue())


def refused(run: subprocess.CompletedProcess, *named: str) -> str:
    """``run``'s stderr, after checking that it failed as a bad input should, naming ``named``."""
    output = run.stdout + run.stderr
    assert run.returncode == 2, output
    assert "Traceback" not in output, output
    for text in named:
        assert text in run.stderr, run.stderr
    return run.stderr


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """A tiny dataset ``d`` and two models trained from it alike, ``a`` and ``b`` (in-process: fast)."""
    root = tmp_path_factory.mktemp("first_use")
    assert main(["collect", "floor-positioning", "--transitions", "2000", "--seed", "2", "--out", str(root / "d")]) == 0
    for name in ("a", "b"):
        assert main(["train", "floor-positioning", "--data", str(root / "d"), "--out", str(root / name),
                     "--override", json.dumps(TINY), "--threads", "1"]) == 0
    return root


def bad_arguments(root: Path) -> dict[str, tuple[list, tuple[str, ...]]]:
    """The first-use report's bad arguments and those handled before it, in the workspace ``root``:
    name -> (arguments, what the error must name); each is refused before any work."""
    cases = {
        "--json at a directory": (["evaluate", "floor-positioning", "--json", root / "a_dir"], ("--json", "a_dir")),
        "--threads 0": (["evaluate", "floor-positioning", "--threads", "0"], ("--threads", ">= 1")),
        "demo --out a file": (["demo", "--out", root / "a_file"], ("--out", "a_file", "is a file")),
        "--planning-time -1": (["evaluate", "floor-positioning", "--planning-time", "-1"],
                               ("--planning-time", "> 0")),
        "unknown planner": (["evaluate", "floor-positioning", "--planner", "nope"],
                            ("--planner", "greedy", "vopp", "rsac")),
        "--episodes 0": (["evaluate", "floor-positioning", "--episodes", "0"], ("--episodes",)),
        "--override not JSON": (["train", "floor-positioning", "--data", root / "d", "--out", root / "m1",
                                 "--override", "{steps: 3}"], ("--override", "JSON")),
        # handled before the report, kept so
        "unknown problem": (["evaluate", "no-such-problem", "--episodes", "1"], ("known problems: floor-positioning",)),
        "missing model": (["evaluate", "floor-positioning", "--model", root / "nowhere"], ("--model", "nowhere")),
        "bfloat16 true model": (["evaluate", "floor-positioning", "--model-dtype", "bfloat16"], ("learned models only",)),
        "unknown planner option": (["evaluate", "floor-positioning", "--planner-option", "bogus=1"],
                                   ("--planner-option", "bogus", "known:")),
        "unknown filter option": (["evaluate", "floor-positioning", "--filter-option", "bogus=1"],
                                  ("--filter-option", "bogus")),
        "filter option of the wrong kind": (["evaluate", "floor-positioning", "--filter-option", "max_stages=abc"],
                                            ("max_stages must be int", "'abc'")),
        "planner option of the wrong kind": (["evaluate", "floor-positioning", "--planner", "greedy",
                                              "--planner-option", "num_samples=abc"], ("num_samples must be int",)),
        "unknown planning task field": (["evaluate", "target-finding", "--planning-task-option", "bogus=1"],
                                        ("no field bogus", "its fields:")),
        "planning task option for an agent": (["evaluate", "floor-positioning", "--planner", "vts", "--model", root / "a",
                                               "--planning-task-option", "discount=0.9"], ("planning task options", "'vts'")),
        "unknown split": (["evaluate", "floor-positioning", "--split", "nope"], ("nope", "splits:")),
        "missing dataset": (["train", "floor-positioning", "--data", root / "nothing", "--out", root / "m2"],
                            ("nothing", "voila collect")),
        "another training config": (["train", "floor-positioning", "--data", root / "d", "--out", root / "a",
                                     "--profile", "paper"], ("another config",)),
        "workers for greedy": (["evaluate", "floor-positioning", "--planner", "greedy", "--workers", "2"],
                               ("workers",)),
        "bench samplers without a model": (["bench", "samplers"], ("MODEL_DIR", "--problem")),
    }
    if not torch.cuda.is_available():
        cases["--device cuda"] = (["evaluate", "floor-positioning", "--device", "cuda"], ("--device cuda", "--device cpu"))
        cases["--device cuda (train)"] = (["train", "floor-positioning", "--data", root / "d", "--out", root / "m3",
                                           "--device", "cuda"], ("--device cuda", "no CUDA GPU"))
    return cases


# the same checks on every subcommand (one place applies them), run in-process: the command's own parser
SAME_CHECKS = {
    "train --threads 0": (["train", "floor-positioning", "--data", "d", "--out", "m", "--threads", "0"], "--threads"),
    "experiment --out a file": (["experiment", "floor-positioning", "--out", "a_file"], "--out a_file is a file"),
    "collect --out under a file": (["collect", "floor-positioning", "--out", "a_file/d"], "a_file is a file"),
    "--particles 0": (["evaluate", "floor-positioning", "--particles", "0"], "--particles must be >= 1"),
    "--workers 0": (["experiment", "floor-positioning", "--out", "x", "--workers", "0"], "--workers must be >= 1"),
    "--lam 0": (["evaluate", "floor-positioning", "--lam", "0"], "--lam must be > 0"),
    "--transitions 0": (["collect", "floor-positioning", "--transitions", "0", "--out", "d0"], "--transitions"),
    "--budget 0": (["bench", "planner", "--budget", "0"], "--budget must be > 0"),
    "--time-limit -5": (["baseline", "rsac", "floor-positioning", "--transitions", "10", "--out", "r",
                         "--time-limit", "-5"], "--time-limit must be > 0"),
    "optimum --samples 1": (["optimum", "floor-positioning", "--samples", "1"], "--samples must be >= 2"),
    "demo --planning-time 0": (["demo", "--planning-time", "0"], "--planning-time must be > 0"),
    "--train-override []": (["experiment", "floor-positioning", "--out", "x", "--train-override", "[]"],
                            "--train-override must be a JSON object"),
}


@pytest.mark.parametrize("case", sorted(SAME_CHECKS))
def test_every_subcommand_checks_its_arguments_alike(case, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a_file").write_text("mine")
    argv, named = SAME_CHECKS[case]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert named in err and len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]  # nothing written


CASES = sorted(bad_arguments(Path("ROOT")))


@pytest.fixture(scope="module")
def refusals(workspace):
    """Every case of :func:`bad_arguments`, run in this process: name -> (completed run, what to name)."""
    (workspace / "a_dir").mkdir()
    (workspace / "a_file").write_text("mine")
    cases = bad_arguments(workspace)
    return {name: (voila_main(*args), named) for name, (args, named) in cases.items()}


def test_the_real_command_refuses_a_bad_argument_alike(workspace):
    """The entry point a user runs: exit status 2, one line, no traceback, as :func:`voila_main` sees it."""
    for case in ("unknown problem", "missing dataset"):
        args, named = bad_arguments(workspace)[case]
        stderr = refused(voila_cli(*args), *named)
        assert len(stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("case", CASES)
def test_a_bad_argument_is_refused_in_one_line_naming_it_before_work(refusals, case):
    run, named = refusals[case]
    stderr = refused(run, *named)
    assert len(stderr.strip().splitlines()) == 1 and "%|" not in stderr  # no progress bar: nothing started


def test_refused_commands_leave_the_users_files_alone(refusals, workspace):
    assert (workspace / "a_file").read_text() == "mine"  # the file an --out pointed at
    assert not list((workspace / "a_dir").iterdir())  # no summary, log or .tmp file in the --json directory
    assert not any((workspace / name).exists() for name in ("m1", "m2", "m3"))


def test_help_shows_every_default_and_one_list_of_planners():
    run = voila_cli("evaluate", "--help")
    assert run.returncode == 0
    text = " ".join(run.stdout.split())
    assert "{greedy,vopp,rsac,vts}" in text and "(default: vopp)" in text
    for default in ("(default: 100)", "(default: 1.0)", "(default: 5000)", "(default: cpu)", "(default: float32)"):
        assert default in text
    from voila.cli import build_parser

    assert build_parser().parse_args(["evaluate", "floor-positioning"]).planner == "vopp"


def test_a_zeroed_weight_file_is_named_with_the_command_that_retrains_it(tmp_path):
    model = tmp_path / "model"
    shutil.copytree(ROOT / "floor-positioning", model)
    weights = model / "transition_distilled.safetensors"
    data = bytearray(weights.read_bytes())
    data[300_000:500_000] = bytes(200_000)  # 200 KB of zeros: still a readable safetensors file
    weights.write_bytes(bytes(data))
    run = voila_main("evaluate", "floor-positioning", "--model", model, *QUICK)
    stderr = refused(run, "transition_distilled.safetensors is damaged", "voila train floor-positioning",
                     f"--out {model}")
    assert "%|" not in stderr  # refused before planning
    assert weights.read_bytes() == bytes(data)


def test_a_damaged_dataset_is_named_with_the_command_that_recollects_it(workspace, tmp_path):
    shutil.copytree(workspace / "d", tmp_path / "d")
    path = tmp_path / "d" / "dataset.safetensors"
    data = bytearray(path.read_bytes())
    data[len(data) // 3:len(data) // 3 + 1000] = bytes(1000)  # zeros among the states
    path.write_bytes(bytes(data))
    run = voila_main("train", "floor-positioning", "--data", tmp_path / "d", "--out", tmp_path / "m",
                    "--override", json.dumps(TINY))
    refused(run, "dataset.safetensors is damaged",
            f"voila collect floor-positioning --transitions 2000 --seed 2 --split default --envs 50")
    assert not (tmp_path / "m").exists()


def _episodes(log: Path) -> list[dict]:
    return [json.loads(line)["episode"] for line in log.read_text().splitlines()[1:]]


def untimed(episode: dict) -> dict:
    return {k: v for k, v in episode.items() if k != "planning_time_per_step"}


def test_episode_logs_survive_a_torn_line_and_changes_of_the_episode_count(tmp_path):
    summary = tmp_path / "eval.json"
    log = tmp_path / "eval.json.episodes.jsonl"
    assert voila_main("evaluate", "floor-positioning", *QUICK, "--json", summary).returncode == 0
    first = _episodes(log)
    assert [e["seed"] for e in first] == [0, 1]

    # a crash mid-write: the last line cut short; the rerun drops it (one line says so) and reruns that episode
    text = log.read_text()
    log.write_text(text[: len(text) - 40])
    run = voila_main("evaluate", "floor-positioning", *QUICK, "--json", summary)
    assert run.returncode == 0 and "Traceback" not in run.stderr
    assert len([line for line in run.stderr.splitlines() if "dropped its last line" in line]) == 1
    assert str(log) in run.stderr
    assert [untimed(e) for e in _episodes(log)] == [untimed(e) for e in first]  # same seeds, same episodes

    # more episodes extend the run, fewer summarise fewer; finished ones are never thrown away
    before = _episodes(log)
    extend = voila_main("evaluate", "floor-positioning", *QUICK[:2], "--episodes", "3", *QUICK[4:], "--json", summary)
    assert extend.returncode == 0 and "2 of the 3 episodes logged already" in extend.stderr
    assert _episodes(log)[:2] == before and json.loads(summary.read_text())["episodes"] == 3
    fewer = voila_main("evaluate", "floor-positioning", *QUICK[:2], "--episodes", "1", *QUICK[4:], "--json", summary)
    assert fewer.returncode == 0 and json.loads(summary.read_text())["episodes"] == 1
    assert len(_episodes(log)) == 3

    # another configuration: refused, naming the log and what differs; the log is kept as it was
    kept = log.read_text()
    refused(voila_main("evaluate", "floor-positioning", *QUICK, "--lam", "2", "--json", summary), str(log), "lam")
    # damage other than a torn last line: refused, naming the file and what to do
    lines = kept.splitlines()
    log.write_text("\n".join([lines[0], lines[1][:20], *lines[2:]]) + "\n")
    damaged = log.read_text()
    refused(voila_main("evaluate", "floor-positioning", *QUICK, "--json", summary), str(log), "line 2", "move it away")
    assert log.read_text() == damaged


def test_a_retrained_identical_model_reuses_the_log_and_another_one_is_refused(workspace, tmp_path):
    a, b = workspace / "a", workspace / "b"
    for name in ("transition_distilled", "observation_distilled", "likelihood"):  # the same weights, other times
        assert (a / f"{name}.safetensors").read_bytes() == (b / f"{name}.safetensors").read_bytes()
    assert (a / "training_summary.json").read_text() != (b / "training_summary.json").read_text()
    summary = tmp_path / "eval.json"
    args = ["--planner", "greedy", "--episodes", "1", "--planning-time", "0.01", "--particles", "100", "--threads", "1",
            "--json", summary]
    assert voila_main("evaluate", "floor-positioning", "--model", a, *args).returncode == 0
    again = voila_main("evaluate", "floor-positioning", "--model", b, *args)
    assert again.returncode == 0 and "1 of the 1 episodes logged already" in again.stderr
    other = tmp_path / "other"
    shutil.copytree(a, other)
    from voila.learning.io import read_json, read_tensors, write_json, write_tensors

    tensors, meta = read_tensors(other / "likelihood.safetensors")
    name = next(k for k in tensors if k.endswith("weight"))
    tensors[name] = tensors[name] + 1e-3
    digest = write_tensors(other / "likelihood.safetensors", tensors, meta)
    write_json(other / "likelihood.json", {**read_json(other / "likelihood.json"), "sha256": digest})
    refused(voila_main("evaluate", "floor-positioning", "--model", other, *args), "model_fingerprint")


def test_ctrl_c_during_training_says_what_was_saved_and_how_to_resume(workspace, tmp_path):
    out = tmp_path / "m"
    slow = {**TINY, "transition_diffusion": {**TINY["transition_diffusion"], "steps": 1_000_000},
            "checkpoint_every_s": 0.2}
    args = ["train", "floor-positioning", "--data", workspace / "d", "--out", out, "--override", json.dumps(slow),
            "--threads", "1"]
    checkpoint = out / "checkpoints" / "transition_diffusion.ckpt.safetensors"

    def start(command: list[str], log: Path) -> subprocess.Popen:
        # stderr (the progress bars) goes to a file: a pipe nobody reads fills and stalls the child
        # SIGINT back to its default in the child: a shell that starts jobs in the background ignores it
        # there, and Python then installs no KeyboardInterrupt handler
        return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=log.open("w"), text=True, env=ENV,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))

    def interrupt(proc: subprocess.Popen, ready, log: Path) -> tuple[int, str, str]:
        watchdog = threading.Timer(120, proc.kill)
        watchdog.start()
        try:
            ready(proc)
            proc.send_signal(signal.SIGINT)
            stdout, _ = proc.communicate()
        finally:
            watchdog.cancel()
        return proc.returncode, stdout, log.read_text()

    def checkpointed(proc):
        while not checkpoint.is_file() and proc.poll() is None:
            threading.Event().wait(0.1)

    command = [sys.executable, "-m", "voila.cli", *map(str, args)]
    proc = start(command, tmp_path / "first.log")
    code, stdout, stderr = interrupt(proc, checkpointed, tmp_path / "first.log")
    assert code == 130 and "Traceback" not in stdout + stderr, stderr
    (message,) = [line for line in stderr.splitlines() if "interrupted" in line]
    assert str(out) in message and "checkpoint" in message
    resume = message.split("resume with: ", 1)[1]
    assert shlex.split(resume)[1:] == [str(a) for a in args]
    assert checkpoint.is_file()

    def resumed(proc):
        for line in proc.stdout:
            if "resuming from step" in line:
                assert int(re.search(r"step (\d+)", line).group(1)) > 0
                return

    proc = start([sys.executable, "-m", "voila.cli", *shlex.split(resume)[1:]], tmp_path / "second.log")
    code, _, stderr = interrupt(proc, resumed, tmp_path / "second.log")
    assert code == 130 and "Traceback" not in stderr


def test_the_figures_say_what_they_show(workspace, tmp_path):
    from voila.experiments.plots import belief_figure, learning_curves_figure
    from voila.learning.nets import ConditionedMLP
    from voila.learning.config import ComponentConfig
    from voila.learning.trainer import fit

    problem = voila.make("floor-positioning")
    spec = copy.copy(problem.spec)  # a problem that labels its goals and summarises a belief in a line
    draw = problem.spec.draw_world

    def draw_world(ax, p):
        draw(ax, p)
        ax.plot([], [], color="tab:green", label="true goal")

    object.__setattr__(spec, "draw_world", draw_world)
    object.__setattr__(spec, "belief_caption", lambda p, particles, weights: f"P(y > 0.5) = "
                       f"{float((weights * (particles[:, 1] > 0.5)).sum()):.2f}")
    problem = dataclasses.replace(problem, spec=spec)
    belief = problem.initial_belief(200, generator=torch.Generator().manual_seed(0))
    planner = voila.GreedyPlanner(problem.task, problem.true_model)
    result = voila.run_episode(problem, planner, problem.true_model, belief, seed=4, max_steps=3, record_particles=True)
    fig = belief_figure(problem, result)
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["belief particles", "true state", "true path",
                                                                   "true goal", "false goal"]
    for ax, step in zip(fig.axes, result.steps):
        title = ax.get_title()
        assert f"action {spec.action_name(step.action)}" in title and "P(y > 0.5) = " in title
        assert ax.get_xlabel() == "x (m)"
        (cloud,) = ax.collections[-1:]
        star = [line for line in ax.lines if line.get_marker() == "*"][0]
        assert cloud.get_zorder() > star.get_zorder() and star.get_markerfacecolor() == "none"

    # a component trained with a held-out loss: raw, smoothed and held-out curves, and what the loss is
    torch.manual_seed(0)
    x, a = torch.randn(256, 3), torch.randint(2, (256,))
    y = x.sum(1, keepdim=True)
    net = ConditionedMLP(3, 2, 1, 16, 2)
    cfg = ComponentConfig(width=16, num_layers=2, steps=30, batch_size=32, lr=1e-2, warmup_steps=2)
    model = tmp_path / "model"
    fit("likelihood", net, lambda i, g: ((net(x[i], a[i]) - y[i]) ** 2).mean(), 200, cfg, model, log_every=5,
        heldout=lambda g: ((net(x[200:], a[200:]) - y[200:]) ** 2).mean())
    shutil.copy(workspace / "a" / "logs" / "transition_diffusion.jsonl", model / "logs")
    fig = learning_curves_figure(model)
    likelihood, transition = fig.axes[:2]
    assert [line.get_label() for line in likelihood.lines] == ["loss of a batch", "smoothed (EMA, 0.98)",
                                                               "held-out rows"]
    # voila train logs the transition denoiser's held-out loss too
    assert [line.get_label() for line in transition.lines][-1] == "held-out rows"
    assert "InfoNCE" in likelihood.get_title() and "v-prediction" in transition.get_title()


def test_the_demo_code_carries_no_durations():
    import inspect

    import voila.commands.demo as demo

    duration = re.compile(r"\b\d+(\.\d+)?\s*(s|sec|seconds?|min|minutes?|h|hours?)\b")
    docstrings = [demo.__doc__] + [f.__doc__ or "" for _, f in inspect.getmembers(demo, inspect.isfunction)]
    assert not [d for d in docstrings if duration.search(d)]
    assert not duration.search(voila_main("demo", "--help").stdout)
