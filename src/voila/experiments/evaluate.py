"""Evaluation runs: N episodes of a planner on a problem, their summary, JSON and a Markdown table.

Finished episodes are appended to ``<json>.episodes.jsonl`` as they end (:class:`EpisodeLog`).
Episodes are independent and keyed by their seed, so a rerun takes the seeds it needs from the
log and runs the others: an interrupted run resumes, a larger ``episodes`` extends it, a
smaller one summarises fewer, and no finished episode is ever dropped. The log's header holds
everything else that decides an episode (configuration but the seed range, the model's
fingerprint, the planner's options, the filter's settings); a log of another header is an error naming the
difference, never overwritten. A last line torn by a crash mid-write is dropped (one line says
so); any other damage is an error naming the file. The summary JSON is written only once every
episode is done.

An evaluation is prepared (:class:`Evaluation`: checks, header, log, the seeds still to run),
its episodes run by a runner, and then summarised. A runner takes picklable
:class:`EpisodeSource` s and ``(source, seed)`` jobs and reports each finished episode back, in any
order: :class:`LocalEpisodes` runs them here one after another, ``voila.cluster.RayEpisodes`` as
Ray tasks. :func:`run_evaluations` hands the episodes of several evaluations to one runner at
once (``voila experiment``, ``voila sweep``); the log, the summary and the tables are the same
code whichever runner ran them.
"""

from __future__ import annotations

import hashlib
import json
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass, is_dataclass, replace
from pathlib import Path

import torch
from tqdm import tqdm

from voila.agent import run_episode, summarize
from voila.baselines import AGENTS, episode_runner
from voila.belief import FilterConfig
from voila.learning.io import CorruptFileError, read_json, sha256_file, write_text
from voila.planning import PLANNERS, make_planner
from voila.pomdp import Task, WorldModel
from voila.problems import Problem

# every name `voila evaluate --planner` takes: belief planners, then agents acting on observations
PLANNER_NAMES = (*sorted(PLANNERS), *sorted(AGENTS))
# EvaluationConfig fields kept out of the log's header: the seed range (episodes are keyed by their seed)
# and the model's path (the header holds its fingerprint)
RUN_KEYS = ("episodes", "seed", "model")


@dataclass(frozen=True)
class EvaluationConfig:
    """What an evaluation run does."""

    planner: str = "vopp"  # planner or agent name (PLANNER_NAMES)
    model: str = "true"  # "true" (the simulator's model) or a learned model's directory
    episodes: int = 100  # number of test runs
    planning_time_s: float = 1.0  # planning budget per step
    seed: int = 0  # episode i uses seed + i (initial state, noise, filter, planner)
    num_particles: int = 5000  # particles of the agent's belief
    lam: float | None = None  # lambda of the SIR filter and the planner's branch weights (None: likelihood_temperature's default)
    device: str = "cpu"  # where the belief and the planner run
    model_dtype: str = "float32"  # a learned model's network dtype: "float32" or "bfloat16" (AMX / tensor cores)
    workers: int = 1  # planner processes (VOPP's root parallelisation, VOPPConfig.num_workers)
    planner_options: tuple[tuple[str, object], ...] = ()  # planner config fields over the problem's defaults, (key, value) pairs
    filter_options: tuple[tuple[str, object], ...] = ()  # FilterConfig fields over the problem's defaults, (key, value) pairs
    planning_task_options: tuple[tuple[str, object], ...] = ()  # task fields the planner sees otherwise, (key, value) pairs (the episode's rewards keep the task's own)
    observe_start: bool = True  # update b_0 by o_0 (the reset's reading) before the first plan


def resolve_world_model(problem: Problem, model: str, device: str = "cpu", dtype: str = "float32") -> WorldModel:
    """``"true"`` -> the model the problem gives the agent as true (its reference world, never a
    "reality" variant); otherwise a learned model's directory, its networks in ``dtype``."""
    if model == "true":
        if dtype != "float32":
            raise ValueError(f"the model dtype applies to learned models only; the true model got {dtype!r}")
        return problem.true_model
    if not Path(model).is_dir():
        raise FileNotFoundError(f"--model must be 'true' or a trained model's directory; {model!r} is neither")
    from voila.learning import load_world_model
    from voila.learning.world_model import read_model_meta

    trained_on = read_model_meta(model).get("problem")
    if trained_on != problem.name:
        raise ValueError(f"the model in {model} was trained on {trained_on!r}, not {problem.name!r}; "
                         f"train one on {problem.name} data with `voila train {problem.name} --data DIR --out DIR`")
    return load_world_model(model, device=device, dtype=dtype)


def model_fingerprint(model: str) -> str:
    """A digest of what a model is, so that an evaluation log is reused for the same model and
    for no other: ``"true"`` for the simulator's model; for a learned world model the sha256 of
    its planning weights (the files, whose only metadata is each module's config) and of the
    ``model.json`` fields that rebuild it; for an agent's run directory (rsac, vts), of its newest
    checkpoint's weights and config, and of its ``agent.json`` (how it acts) if it has one.
    Training times, paths and logs do not enter it, so a retrained model with the same weights
    has the same fingerprint."""
    if model == "true":
        return "true"
    from voila.learning.world_model import planning_components, read_model_meta

    directory = Path(model)
    if (directory / "model.json").is_file():
        meta = read_model_meta(directory)
        names = planning_components(meta)
        described = {k: meta.get(k) for k in ("problem", "state_dim", "state_kinds", "observed_dims", "obs_shape",
                                              "obs_dtype", "num_actions")}
        if meta.get("observation_view") is not None:
            described["observation_view"] = meta["observation_view"]
        weights = {name: sha256_file(directory / f"{name}.safetensors") for name in names}
    else:
        from voila.baselines.checkpoint import latest_checkpoint

        name = latest_checkpoint(directory)
        header = read_json(directory / f"{name}.json")
        described = {k: header.get(k) for k in ("config", "env")}
        if (directory / "agent.json").is_file():  # how the agent acts (vts: its filter, its simulations)
            described["agent"] = read_json(directory / "agent.json")
        weights = {name: sha256_file(directory / f"{name}.safetensors")}
    text = json.dumps({"model": described, "weights": weights}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def planner_options(planner) -> dict | None:
    """A planner's configuration other than its seed (JSON-ready), for the header of an episode
    log: a log written under other planner defaults (say, before a change of ``VOPPConfig``) is
    then not resumed as if it were this planner's. ``None`` for a planner without a dataclass
    ``config``."""
    config = getattr(planner, "config", None)
    if config is None or not is_dataclass(config):
        return None
    plain = (bool, int, float, str, type(None))
    return {k: v if isinstance(v, plain) else str(v) for k, v in asdict(config).items() if k != "seed"}


def markdown_table(summary: dict, title: str = "") -> str:
    """A two-column Markdown table of a summary."""
    rows = [
        ("episodes", f"{summary['episodes']}"),
        ("success rate (%)", f"{100 * summary['success_rate']:.1f}"),
        (
            "avg total discounted reward",
            f"{summary['discounted_return_mean']:.1f} +- {summary['discounted_return_se']:.1f}",
        ),
        ("steps (mean)", f"{summary['steps_mean']:.1f}"),
        ("planning time per step (s)", f"{summary['planning_time_per_step_mean']:.3f}"),
    ]
    lines = [f"| {title or 'metric'} | value |", "|---|---|", *(f"| {k} | {v} |" for k, v in rows)]
    return "\n".join(lines)


def planner_config_options(problem: Problem, config: EvaluationConfig) -> dict:
    """The planner's config fields: the problem's defaults for this planner, then the run's own."""
    return {**problem.spec.planner_options.get(config.planner, {}), **dict(config.planner_options)}


def likelihood_temperature(problem: Problem, config: EvaluationConfig) -> float:
    """lambda of the run: its own, else 1 for the true model (its likelihood is exact) and the
    problem's ``learned_lam`` for a learned one (InfoNCE leaves the scale of l free)."""
    if config.lam is not None:
        return config.lam
    return 1.0 if config.model == "true" else problem.spec.learned_lam


def planning_task(problem: Problem, config: EvaluationConfig) -> Task:
    """The task the planner plans with: the problem's, with the run's ``planning_task_options``;
    the episode's rewards and its end always come from the problem's own task."""
    return problem.task_with(dict(config.planning_task_options))


def filter_config(problem: Problem, config: EvaluationConfig) -> FilterConfig:
    """The SIR filter's settings: the problem's defaults, then the run's options and lambda."""
    return FilterConfig(**{**problem.spec.filter_options, **dict(config.filter_options),
                           "lam": likelihood_temperature(problem, config)})


def _differences(logged: dict, wanted: dict) -> list[str]:
    """The keys (``outer.inner`` inside dicts) whose values differ between two headers."""
    out = []
    for key in sorted(set(logged) | set(wanted)):
        a, b = logged.get(key), wanted.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += [f"{key}.{inner}" for inner in _differences(a, b)]
        elif a != b:
            out.append(key)
    return out


class EpisodeLog:
    """An evaluation's episode log, JSON lines: ``{"header": {...}}``, then one ``{"episode":
    {"seed": ..., **totals}}`` per finished episode, appended as it ends. ``episodes`` maps the
    seeds already logged to their records. Opening it repairs a last line torn by a crash (the
    line is dropped, and one line on stderr says so); it raises :class:`CorruptFileError` for any
    other damage and ``ValueError`` for a log of another header, both naming the file and what
    to do, and then leaves the file as it was."""

    def __init__(self, path: str | Path, header: dict):
        self.path, self.header = Path(path), header
        self.episodes: dict[int, dict] = {}
        text = self._text() if self.path.is_file() else ""
        # last: "" after a final newline; else a line cut short, or one complete but for its newline
        *lines, last = text.split("\n")
        records = self._records(lines)
        torn = ""
        if last.strip():
            try:
                records += self._records([last], first=len(lines) + 1)
                lines.append(last)
            except CorruptFileError:
                torn = last
        if records:
            logged = {k: v for k, v in records[0].items() if k not in RUN_KEYS}  # older logs held them
            if logged != header:
                raise ValueError(f"{self.path} logs episodes of another run (its "
                                 f"{', '.join(_differences(logged, header)[:6])} differ); log this run elsewhere "
                                 "(another --json, or another --out for `voila experiment` and `voila demo`), or "
                                 "move that log away to rerun its episodes")
            for record in records[1:]:
                self.episodes.setdefault(record["seed"], record)
        if torn:
            print(f"{self.path}: dropped its last line ({len(torn)} characters), cut short by a crash mid-write; "
                  "that episode runs again", file=sys.stderr)
        kept = "".join(line + "\n" for line in lines if line.strip()) if records else json.dumps({"header": header}) + "\n"
        if kept != text:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            write_text(self.path, kept)

    def _damaged(self, what: str) -> CorruptFileError:
        return CorruptFileError(f"{self.path} is damaged: {what}; move it away (its episodes then run again) or "
                                "restore it from a copy")

    def _text(self) -> str:
        try:
            return self.path.read_text()
        except UnicodeDecodeError as error:
            raise self._damaged(f"it is not text ({error})") from None

    def _records(self, lines: list[str], first: int = 1) -> list[dict]:
        """The header (from line 1) and the episode records of ``lines`` (numbered from ``first``)."""
        records = []
        for number, line in enumerate(lines, first):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError as error:
                raise self._damaged(f"line {number} is not JSON ({error})") from None
            if number == 1:
                if not isinstance(record, dict) or not isinstance(record.get("header"), dict):
                    raise self._damaged("line 1 is not the log's header")
                records.append(record["header"])
                continue
            episode = record.get("episode") if isinstance(record, dict) else None
            if not isinstance(episode, dict) or not isinstance(episode.get("seed"), int):
                raise self._damaged(f"line {number} is not an episode record")
            records.append(episode)
        return records

    def append(self, episode: dict) -> None:
        """Log a finished episode (``{"seed": ..., **totals}``)."""
        self.episodes[int(episode["seed"])] = episode
        with self.path.open("a") as f:
            f.write(json.dumps({"episode": episode}) + "\n")


class EpisodesFailed(RuntimeError):
    """Episodes that raised (on Ray: the others finished and are logged); ``failures`` maps each
    failed episode's seed to its traceback."""

    def __init__(self, failures: dict[int, str]):
        self.failures = failures
        seeds = ", ".join(str(seed) for seed in sorted(failures))
        super().__init__(f"{len(failures)} episode(s) failed (seeds {seeds}; their tracebacks above); the others "
                         "are logged, and a rerun runs only the missing seeds")


@dataclass
class EpisodeSource:
    """What running one episode of an evaluation needs, picklable (a Ray worker gets it once):
    the problem (its split and task options), the configuration and the agent's world model
    (``None`` for an observation-based agent, loaded from ``config.model`` where it runs)."""

    problem: Problem
    config: EvaluationConfig
    world_model: WorldModel | None


class EpisodeRunner:
    """``seed -> {"seed": seed, **totals}``: one test episode of an :class:`EpisodeSource` (a fresh
    planner seeded by the episode's seed, b_0 drawn with seed + 2, then :func:`run_episode`)."""

    def __init__(self, source: EpisodeSource):
        self.source = source
        problem, config = source.problem, source.config
        self._run_agent = episode_runner(problem, config.planner, config.model, config.planning_time_s,
                                         dict(config.planner_options))  # None for a belief planner
        self._options = planner_config_options(problem, config)
        self._filter = filter_config(problem, config)
        self._lam = likelihood_temperature(problem, config)  # the filter's lambda, for the planner's branches too
        self._task = None if self._run_agent is not None else planning_task(problem, config)

    def __call__(self, seed: int) -> dict:
        problem, config, world_model = self.source.problem, self.source.config, self.source.world_model
        if self._run_agent is not None:
            return {"seed": seed, **self._run_agent(seed).totals()}
        planner = make_planner(config.planner, self._task, world_model, seed=seed, lam=self._lam,
                               workers=config.workers, options=self._options)
        generator = torch.Generator(config.device).manual_seed(seed + 2)
        belief = problem.initial_belief(config.num_particles, generator=generator, device=config.device)
        result = run_episode(problem, planner, world_model, belief, planning_time_s=config.planning_time_s,
                             filter_config=self._filter, seed=seed, observe_start=config.observe_start)
        return {"seed": seed, **result.totals()}


class Evaluation:
    """One evaluation run, prepared: its configuration checked, the log's header built, the log
    opened (see the module doc) and the seeds it still needs (``pending``). :func:`run_evaluations`
    runs those; :meth:`results` then summarises and writes the JSON."""

    def __init__(self, problem: Problem, config: EvaluationConfig, json_path: str | Path | None = None,
                 world_model: WorldModel | None = None):
        if config.planner not in PLANNER_NAMES:
            raise KeyError(f"unknown planner {config.planner!r}; known planners: {', '.join(PLANNER_NAMES)}")
        if config.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {config.episodes}")
        if json_path is not None and Path(json_path).is_dir():
            raise IsADirectoryError(f"{json_path} is a directory; give the summary a file path")
        config = replace(config, lam=likelihood_temperature(problem, config))  # the header holds the lambda used
        agent = config.planner in AGENTS
        if agent and config.model_dtype != "float32":
            raise ValueError(f"the model dtype applies to learned world models, not to the {config.planner!r} agent")
        if agent and config.workers != 1:
            raise ValueError(f"workers apply to planners, not to the {config.planner!r} agent")
        if agent and config.num_particles != EvaluationConfig.num_particles:
            raise ValueError(f"the particle count applies to VOiLA's belief, not to the {config.planner!r} agent "
                             "(VTS's own filter: the planner option num_particles, e.g. "
                             "--planner-option num_particles=100)")
        if agent and config.planning_task_options:
            raise ValueError(f"planning task options apply to VOiLA's planners, not to the {config.planner!r} agent")
        if agent:
            # a missing agent, one of another problem, or a bad option fails here
            episode_runner(problem, config.planner, config.model, config.planning_time_s, dict(config.planner_options))
        else:
            world_model = world_model or resolve_world_model(problem, config.model, config.device, config.model_dtype)
        self.problem, self.config, self.json_path = problem, config, json_path
        self.source = EpisodeSource(problem, config, None if agent else world_model)
        header = {"problem": problem.name, "split": problem.split,
                  **{k: v for k, v in asdict(config).items() if k not in RUN_KEYS + ("planning_task_options",)},
                  "model_fingerprint": model_fingerprint(config.model)}
        if not agent:
            probe = make_planner(config.planner, planning_task(problem, config), world_model, seed=config.seed,
                                 lam=config.lam, workers=config.workers, options=planner_config_options(problem, config))
            header["planner_options"] = planner_options(probe)
            if config.planning_task_options:  # logs of runs planning with the task's own lack the key
                header["planning_task"] = dict(config.planning_task_options)
            # the filter as it runs (the problem's defaults under the run's options): a log written
            # before a default changed is not resumed; a wrong kind or range fails before the log opens
            header["filter"] = asdict(filter_config(problem, config))
        self.header = json.loads(json.dumps(header))  # as the log holds it (tuples become lists)
        self.log = EpisodeLog(str(json_path) + ".episodes.jsonl", self.header) if json_path is not None else None
        self.seeds = range(config.seed, config.seed + config.episodes)
        logged = self.log.episodes if self.log is not None else {}
        self.done = {seed: logged[seed] for seed in self.seeds if seed in logged}
        if self.done:
            print(f"{self.log.path}: {len(self.done)} of the {config.episodes} episodes logged already; running the "
                  f"other {config.episodes - len(self.done)}", file=sys.stderr)

    @property
    def pending(self) -> list[int]:
        """The seeds not yet run, in order."""
        return [seed for seed in self.seeds if seed not in self.done]

    def record(self, episode: dict) -> None:
        """Keep (and log) a finished episode ``{"seed": ..., **totals}``."""
        self.done[episode["seed"]] = episode
        if self.log is not None:
            self.log.append(episode)

    def results(self) -> dict:
        """``{**summary, "config": ..., "per_episode": [...]}`` of every seed (all must be done),
        also written to the JSON path."""
        missing = self.pending
        if missing:
            raise RuntimeError(f"episodes {missing} of {self.json_path or 'this evaluation'} have not run")
        per_episode = [{**self.done[seed], "index": i} for i, seed in enumerate(self.seeds)]
        results = {**summarize(per_episode),
                   "config": {**self.header, **{k: getattr(self.config, k) for k in RUN_KEYS}},
                   "per_episode": per_episode}
        if self.json_path is not None:
            write_text(self.json_path, json.dumps(results, indent=2))
        return results


class LocalEpisodes:
    """Runs episodes one after another in this process (the default). The first episode that
    raises stops the run (its traceback is the error's)."""

    def run(self, sources: dict, jobs: list[tuple], on_done: Callable[[tuple, dict], None]) -> dict:
        """Run ``jobs`` ((source key, seed) pairs; ``sources`` maps keys to
        :class:`EpisodeSource`), calling ``on_done(job, episode)`` as each ends; returns the
        failures (none here: an error propagates)."""
        runners = {}
        for key, seed in jobs:
            if key not in runners:
                runners[key] = EpisodeRunner(sources[key])
            on_done((key, seed), runners[key](seed))
        return {}


def run_evaluations(evaluations: list[Evaluation], runner=None, progress: bool = True, desc: str = "",
                    on_episode: Callable[[int, int, dict], None] | None = None) -> list[dict]:
    """Run the pending episodes of every evaluation, all submitted at once to ``runner``
    (:class:`LocalEpisodes` by default, or a :class:`voila.cluster.RayEpisodes`), with one
    progress bar over all of them; episodes are logged as they come back, in whatever order.
    ``on_episode(e, i, episode)`` is called for episode ``i`` of evaluation ``e`` as it is logged.
    Returns each evaluation's :meth:`Evaluation.results`; if some episodes raised (on Ray, where
    the others go on), raises :class:`EpisodesFailed` once the others are done."""
    runner = runner or LocalEpisodes()
    total = sum(len(e.seeds) for e in evaluations)
    initial = sum(len(e.done) for e in evaluations)
    if not desc:
        first = evaluations[0]
        desc = f"{first.config.planner} on {first.problem.name}" + (f" ({len(evaluations)} runs)"
                                                                   if len(evaluations) > 1 else "")
    bar = tqdm(total=total, initial=initial, desc=desc, disable=not progress)
    successes = [sum(e["success"] for e in ev.done.values()) for ev in evaluations]

    def done(job: tuple, episode: dict) -> None:
        index, seed = job
        evaluation = evaluations[index]
        evaluation.record(episode)
        successes[index] += bool(episode["success"])
        if on_episode is not None:
            on_episode(index, seed - evaluation.config.seed, episode)
        bar.update(1)
        bar.set_postfix(success=f"{sum(successes)}/{bar.n}",
                        ret=f"{episode['discounted_return']:.1f}")

    try:
        failures = runner.run({i: e.source for i, e in enumerate(evaluations)},
                              [(i, seed) for i, e in enumerate(evaluations) for seed in e.pending], done)
    finally:
        bar.close()
    if failures:
        raise EpisodesFailed({seed: trace for (_, seed), trace in failures.items()})
    return [evaluation.results() for evaluation in evaluations]


def evaluate(
    problem: Problem,
    config: EvaluationConfig,
    json_path: str | Path | None = None,
    progress: bool = True,
    world_model: WorldModel | None = None,
    on_episode: Callable[[int, dict], None] | None = None,
    runner=None,
) -> dict:
    """Run episodes ``config.seed .. config.seed + config.episodes - 1``, those not already in the
    log beside ``json_path`` (see the module doc), here or on ``runner`` (see
    :func:`run_evaluations`); returns ``{**summary, "config": ..., "per_episode": [...]}``.
    ``on_episode(i, episode)`` is called after each episode run."""
    evaluation = Evaluation(problem, config, json_path, world_model)
    callback = None if on_episode is None else (lambda _, i, episode: on_episode(i, episode))
    return run_evaluations([evaluation], runner, progress=progress, on_episode=callback)[0]
