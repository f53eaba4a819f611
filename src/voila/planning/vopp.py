"""VOPP: the vectorized online POMDP planner, with progressive widening for continuous observations.

The method (the paper's sections "Online POMDP Planning" and "Online belief-space planning"),
built on Partially Observable Reference Policy Programming (PORPP). Symbols:

- Psi(b, a): preferences over belief-action pairs; eta > 0 the temperature.
- V(b) = (1/eta) log sum_a exp(eta Psi(b, a)), a log-sum-exp over all |A| actions.
- The reference preference of b is Psi_0(b) = H(b) + (1/eta) log pi_0(a | b) = H(b) - log|A| / eta
  (pi_0 uniform, H(b) the node's current leaf estimate). Every action enters its first PORPP
  update from Psi_0(b), whatever the order in which the actions of b were first tried, and an
  action not yet expanded counts in V(b) at Psi_0(b), so a node with no expanded action is worth
  exactly H(b).
- In the tree, the tried actions are sampled from the reference policy softmax(eta Psi(b, .));
  at the root the planner acts argmax_a Psi(root, a) over the expanded actions.
- Backup (PORPP): Psi(b, a) <- Psi(b, a) - V(b) + Q(b, a) for the expanded actions, with
  Q(b, a) = C(a) / N(a) + gamma sum_o (N(o) / N(a)) V(o): C(a) the sum of immediate rewards,
  N(a) the visits (terminated simulations included, contributing zero continuation), N(o) the
  arrivals at observation child o. Then V(b) is recomputed.
- The value a node passes to its parent's Q while some of its actions are untried
  (``partial_value``): H(b) (``"leaf"``, the default: the node counts as a leaf until every
  action has been tried) or the log-sum-exp V(b) (``"soft"``). The soft value of a sparse node
  mixes the Q of the few actions its random order opened with the KL penalty of a soft maximum
  (up to log|A| / eta, and it shrinks only as backups accumulate), and the bias compounds level
  after level; with ``"leaf"`` a partly tried node passes up its leaf estimate, which does not
  depend on the order in which its actions were opened.
- In the descent, an opened action the node has not yet backed up is taken first (uniformly
  among such actions), as MCTS expands untried actions before it selects among tried ones.
- Progressive widening (PW) with k_o, alpha_o > 0: an action node gets a new observation branch,
  made from a newly sampled observation, while |C(a)| < k_o N(a)^alpha_o; otherwise the
  simulation joins an existing branch, chosen uniformly. (The observation o ~ Z(s', a) of the
  opening state s' is drawn when the branch is first joined: it is needed only then, and most
  branches are never joined.) A joining simulation's successor state
  is replaced by a conditional sampling-importance-resampling draw among K candidates: the
  branch's reference state (a draw from the branch posterior b(s' | b, a, o): first the state that
  produced o, then the latest such draw), the simulation's own successor and K - 2 successors of
  the same action node's group (draws of the predictive), weighted by exp(l(s', a, o) / lambda),
  l the world model's ``log_likelihood``. The draw is again a posterior draw whatever K, and the
  reference moves to it, so arrivals at a branch follow its posterior rather than copy the state
  that opened it (``tests/test_vopp_posterior.py``: a Kalman posterior and Tiger's belief update).
- Action progressive widening with k_a > 0, alpha_a >= 0 (an addition to the paper's VOPP): the
  simulations at belief node b sample only among the first ceil(k_a N(b)^alpha_a) actions of the
  node's own random order (all |A| once N(b) is large). A sparsely visited node then spends its
  few simulations on one or two actions instead of one each, so its value is an average over its
  simulations rather than the best of several single-simulation estimates (a maximum over noisy
  estimates is biased upwards, and the bias grows with the number of actions it is taken over).

Each iteration draws a batch of root states from the particle belief and descends
level by level for all of them at once; simulations are grouped by their action node with one
sort per level and the PW decisions of all groups are taken together (a group of m arrivals at
a node with N(a) visits after them and C0 children creates min(m, max(0, ceil(k_o N(a)^alpha_o)
- C0)) branches, the first ones of the group; the rest join uniformly among all its branches,
old and new). After the descent the visited nodes are backed up bottom-up, level by level. The
depth of an iteration t = 1, 2, ... is min(int(depth_beta * t^depth_alpha + 1), max_depth).
Only visited nodes are backed up (their Q can have changed); a node off this iteration's paths
keeps its preferences until a simulation passes it again.

Batch sizes: under a time budget each batch is sized from the time left and the measured cost of a
level (``target_iterations``): the largest power of two that lets the remaining target iterations
fit, at least ``min_parallel_sims`` and at most ``max_parallel_sims``. On the CPU a level's
operations have a fixed cost of a few microseconds each whatever their size (batches are sized at
the cost per simulation of the largest recent one: :class:`LevelCost`), so a cheap model (a
simulator's true model) plans more simulations a second in larger batches (on FloorPositioning 1.4x
as many in batches of 4,096 as of 2,048, 2x in batches of 16,384), while a costly one (a learned
model's networks) plans in smaller batches, down to ``min_parallel_sims``, so that several PORPP
iterations still fit: each backup sharpens the policy that guides the next descent, and the same
simulations in more iterations plan better (README, "Planner throughput"). A batch is never larger
than lets ``MIN_LEVELS`` levels fit before the deadline. Planning stops at the time budget (a
descent stops early when the remaining time only covers the backup), unless a fixed budget
``simulations`` is set: then every plan runs exactly that many simulations (iterations of
``num_parallel_sims``, the last one what is left) whatever the time, and its result depends on the
seed alone (the same on any machine, under any load, in any process).

Root parallelisation (``num_workers > 1``, CPU only): that many worker processes, one thread
each, grow one tree each from the belief with seeds of their own for the same budget (and
a fixed ``simulations`` each); the root's Q are combined by visits, the planner acts argmax_a of the
combined Q, and ``info`` sums the counts (see :mod:`voila.planning.parallel`). Within one process
many passes are too short to split over threads and sorts and scatters run on one thread, so
independent trees in separate processes are how the search uses more than one core.

Leaf valuation: a state arriving at a node is valued by the task's ``heuristic_value`` (or 0
when the task has none, or with ``leaf_value="zero"``); the node's leaf estimate H(b) is the
minimum over its arrivals (``leaf_estimate="min"``, the default) or their mean (``"mean"``).
There is no rollout: the prior of unexpanded actions carries H(b) into V(b). A heuristic of a
known state is blind to uncertainty: its mean over a belief that mixes hypotheses is the QMDP
value, which credits the belief as if the state were about to be revealed, so a planner that
values its frontier that way gains nothing by looking and procrastinates. The minimum values a
mixed belief at its worst hypothesis and a resolved one at about its mean, so gathering
information pays inside the tree.

Tensor layout and reuse: the tree lives in :class:`~voila.planning.tree.BeliefTree` tables that
grow by doubling and are reused from one ``plan`` call to the next. Finished simulations stay in
the batch, parked at the sink node (fixed shapes); node indices are int64. Three places take a
compacted subset instead of a fixed-shape mask, on purpose: the rows of newly created nodes
(written as one contiguous slice), the joining simulations' resampling (K likelihood evaluations
each, and the observation of a branch joined for the first time: both would be wasted on the
creators, the majority at deep levels, most of whose branches are never joined) and the
distinct nodes of a backup level (shallow levels repeat a few nodes thousands of times). Each level reads a handful of counts on the host (new nodes,
moved blocks, simulations still going), which sizes those subsets.
"""

from __future__ import annotations

import math
import statistics
import time
from collections import deque
from dataclasses import dataclass

import torch

from voila.belief import ParticleBelief
from voila.ops import repeated, select, transposed
from voila.options import check_kinds
from voila.planning import parallel
from voila.planning.base import Planner
from voila.planning.tree import LEAF_ESTIMATES, ROOT, SINK, UNSET_PSI, BeliefTree
from voila.pomdp import Task, WorldModel, unchecked


MIN_LEVELS = 3  # a batch is cut to what lets this many descent levels fit in the time left
LEVEL_MARGIN = 1.5  # a level is started only if 1.5x its estimated cost fits before the deadline
INITIAL_TREE_ROWS = 1 << 21  # belief nodes the tree is first allocated for (rows are cleared, and so touched, only as they are used): a second's plan on a cheap model (600K-900K nodes) fits without growing, so the tables are not doubled at the next plan's reset, whose fresh pages would cost that plan ~0.2 s of page faults


@dataclass(frozen=True)
class VOPPConfig:
    """Options of :class:`VOPP` (symbols as in the module docstring).

    What the defaults favour: many iterations a plan (every backup sharpens the PORPP policy
    softmax(eta Psi) that guides the next descent): batches sized so that 8 iterations fit, grown up
    to 8,192 where the model is cheap (FloorPositioning's true model: more simulations a second, no
    worse plans than a cap of 4,096; batches of 16,384 for 4 iterations were faster still but
    planned slightly worse) and shrunk down to 512 where it is costly (a learned model; at the same
    number of simulations, 4 iterations of 512 planned better than one of 2,048 with
    FloorPositioning's true model, and under a time budget the learned model planned no worse in
    512s: README, "Planner throughput"); the full depth from the
    first iteration (the leaf heuristic values the frontier, so deep paths are informative early);
    few observation branches per action node (k_o N^0.25), so that belief nodes keep enough
    simulations to hold a mixture of hypotheses a few levels deep; action widening and the minimum
    leaf estimate (see the module docstring). ``voila bench planner`` measures the default beside
    fixed batches.
    """

    eta: float = 2.0  # eta: temperature of the reference policy softmax(eta Psi) and of V
    gamma: float | None = None  # discount; None takes the task's
    num_parallel_sims: int = 2048  # simulations descended together in an iteration: a fixed budget's batch, and a time budget's with target_iterations=None
    min_parallel_sims: int = 512  # time budget: the least a batch shrinks to where target_iterations iterations do not fit (a costly model), unless the deadline cuts it
    max_parallel_sims: int = 8192  # time budget: the most a batch grows to while target_iterations iterations still fit
    target_iterations: int | None = 8  # time budget: batches sized from the time left and the measured cost so that about this many iterations fit, between min_ and max_parallel_sims (None: always num_parallel_sims)
    max_depth: int = 15  # deepest level an iteration may reach
    depth_beta: float = 15.0  # depth schedule: depth_t = min(int(beta * t^alpha + 1), max_depth)
    depth_alpha: float = 1.0  # exponent of the depth schedule
    k_o: float = 1.0  # k_o: PW allows |C(a)| < k_o N(a)^alpha_o observation branches
    alpha_o: float = 0.25  # alpha_o: PW exponent
    lam: float = 1.0  # lambda: temperature dividing log-likelihoods when resampling at a branch
    num_candidates: int = 4  # K >= 2: candidate successor states per joining simulation
    k_a: float = 1.0  # k_a: action PW lets simulations at b choose among ceil(k_a N(b)^alpha_a) actions
    alpha_a: float = 0.5  # alpha_a: action PW exponent (k_a >= |A| turns action PW off)
    leaf_value: str = "heuristic"  # "heuristic" (the task's, 0 if it has none) or "zero"
    leaf_estimate: str = "min"  # H(b) from the arrivals' leaf values: "min", "mean" or "mean_minus_sd"
    partial_value: str = "leaf"  # V(b) passed up while some action of b is untried: "leaf" (H(b)) or "soft" (the log-sum-exp)
    simulations: int | None = None  # fixed budget: this many simulations per plan, the time budget ignored (None: the time budget)
    device: str | None = None  # torch device of the search; None: the belief's device
    num_workers: int = 1  # CPU root parallelisation: processes growing one tree each, one thread each (parallel.py)
    dtype: torch.dtype = torch.float32  # float dtype of states, preferences and values (running sums are float64)
    seed: int = 0  # seed of the planner's random generator

    def __post_init__(self):
        check_kinds(self)  # numbers and names of the annotated kind first
        checks = [
            (self.eta > 0, f"eta must be > 0, got {self.eta}"),
            (self.gamma is None or 0 <= self.gamma <= 1, f"gamma must be in [0, 1], got {self.gamma}"),
            (self.num_parallel_sims >= 1, f"num_parallel_sims must be >= 1, got {self.num_parallel_sims}"),
            (
                1 <= self.min_parallel_sims <= self.max_parallel_sims,
                f"need 1 <= min_parallel_sims <= max_parallel_sims, got {self.min_parallel_sims} and {self.max_parallel_sims}",
            ),
            (self.max_depth >= 1, f"max_depth must be >= 1, got {self.max_depth}"),
            (self.depth_beta > 0 and self.depth_alpha >= 0, "depth_beta must be > 0 and depth_alpha >= 0"),
            (self.k_o > 0 and self.alpha_o > 0, f"k_o and alpha_o must be > 0, got {self.k_o}, {self.alpha_o}"),
            (self.lam > 0, f"lambda must be > 0, got {self.lam}"),
            (self.num_candidates >= 2, f"num_candidates must be >= 2, got {self.num_candidates}"),
            (self.k_a > 0 and self.alpha_a >= 0, f"k_a must be > 0 and alpha_a >= 0, got {self.k_a}, {self.alpha_a}"),
            (self.leaf_value in ("heuristic", "zero"), f"leaf_value must be 'heuristic' or 'zero', got {self.leaf_value!r}"),
            (self.partial_value in ("leaf", "soft"), f"partial_value must be 'leaf' or 'soft', got {self.partial_value!r}"),
            (self.leaf_estimate in LEAF_ESTIMATES, f"leaf_estimate must be one of {LEAF_ESTIMATES}, got {self.leaf_estimate!r}"),
            (self.simulations is None or self.simulations >= 1, "simulations must be >= 1 or None"),
            (self.target_iterations is None or self.target_iterations >= 1, "target_iterations must be >= 1 or None"),
            (
                self.dtype.is_floating_point and torch.finfo(self.dtype).max > 1e3 * UNSET_PSI,
                f"dtype must be a float dtype with float32's range (float32, float64 or bfloat16), got {self.dtype}: "
                f"the tree marks untried actions with {UNSET_PSI:g}",
            ),
            (self.num_workers >= 1, f"num_workers must be >= 1, got {self.num_workers}"),
            (
                self.num_workers == 1 or self.device in (None, "cpu"),
                f"num_workers > 1 parallelises over CPU cores; on device {self.device!r} use num_workers=1",
            ),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)

    def depth_at(self, iteration: int) -> int:
        """The search depth of iteration ``iteration`` (1, 2, ...)."""
        return min(int(self.depth_beta * iteration**self.depth_alpha + 1), self.max_depth)


class VOPP(Planner):
    """The vectorized online POMDP planner over any :class:`WorldModel` and :class:`Task`.

    ``plan(belief, time_budget_s)`` builds a fresh tree from ``belief`` and returns
    ``(action, info)``: ``action`` a plain int (argmax_a Psi(root, a)) and ``info`` with
    ``simulations``, ``sim_steps`` (world-model transitions inside the search), ``max_depth``
    (deepest level reached), ``tree_nodes`` (belief nodes), ``action_nodes``, ``iterations``,
    ``time_s``, ``root_psi`` (Psi(root, .)) and ``root_q`` (Q(root, .)), NaN for unexpanded
    actions, and ``root_visits`` (N(root, .)); with ``num_workers > 1`` the counts are summed
    (maxed for ``max_depth``) over the workers, ``root_q`` is their visit-weighted combination,
    ``root_psi`` is left out (see :mod:`voila.planning.parallel`), and ``workers`` and ``cpu_s``
    (the workers' CPU time) join.
    """

    def __init__(self, task: Task, world_model: WorldModel, config: VOPPConfig = VOPPConfig()):
        if task.num_actions != world_model.num_actions:
            raise ValueError(
                f"the task has {task.num_actions} actions but the world model {world_model.num_actions}"
            )
        self.task, self.world_model, self.config = task, world_model, config
        self.num_actions = world_model.num_actions
        self.gamma = task.discount if config.gamma is None else config.gamma
        self._log_num_actions_over_eta = math.log(self.num_actions) / config.eta
        self._eta_base2 = config.eta / math.log(2)  # eta log2(e): preferences scaled for exp2 and log2
        use_heuristic = config.leaf_value == "heuristic" and callable(getattr(task, "heuristic_value", None))
        self._heuristic = task.heuristic_value if use_heuristic else None
        self.tree: BeliefTree | None = None
        self._generator: torch.Generator | None = None
        self._backup_s_per_level = 0.0  # running estimate, to stop the descent in time
        self._level_cost = LevelCost()  # a descent level's time against its batch, from the levels timed
        self._workers: parallel.WorkerPool | None = None  # num_workers > 1: started here, outside any plan's budget
        self._worker_key: int | None = None  # this planner's id in its worker pool
        self._fresh_tree = False  # the tree was just made (here): the first plan uses it as it is
        self._context_dim = 0  # width C of the world model's likelihood context (set with the tree)
        self._closed_logit: torch.Tensor | None = None  # 0-d logit of actions action widening keeps closed (set with the tree)
        self._unset_psi: torch.Tensor | None = None  # 0-d UNSET_PSI in the search dtype (set with the tree)
        if config.num_workers > 1:
            self._workers = parallel.worker_pool(task, world_model, config.num_workers)
            self._worker_key = parallel.register_planner(self, self._workers)
        else:  # the tree's tables are allocated, and the model's cost first measured, outside any plan's budget
            with torch.inference_mode():
                self._prepare(torch.device(config.device or "cpu"))
            self._fresh_tree = True
            self._measure_model(torch.device(config.device or "cpu"))

    # --- public API -----------------------------------------------------------------------
    def plan(self, belief: ParticleBelief, time_budget_s: float) -> tuple[int, dict]:
        start = time.perf_counter()
        self._check_inputs(belief, time_budget_s)
        cfg = self.config
        if cfg.num_workers > 1:
            return self._plan_in_workers(belief, time_budget_s, start)
        device = torch.device(cfg.device) if cfg.device is not None else belief.particles.device
        if belief.particles.device != device:
            belief = belief.to(device)
        deadline = start + time_budget_s if cfg.simulations is None else math.inf  # fixed budget: no deadline
        # Inference mode: no autograd bookkeeping (version counters, views) on the search's many
        # small operations, about a tenth of a tiny operation's cost on CPU. The tree's tables are
        # inference tensors (allocated in inference mode here and in __init__), written only there.
        with torch.inference_mode(), unchecked():
            tree = self._prepare(device)
            sims_per_iteration = self._batch(deadline, 0, 0)
            iterations = simulations = 0
            sim_steps = torch.zeros((), dtype=torch.long, device=device)
            deepest = 0
            while True:
                iterations += 1
                root_states = belief.sample(sims_per_iteration, self._generator).to(cfg.dtype)
                # Systematic resampling returns the states in particle order; the descent's groups
                # take their first members to open branches, so the order must be random.
                order = torch.randperm(sims_per_iteration, generator=self._generator, device=device)
                root_states = root_states.index_select(0, order)
                levels, steps, depth = self._descend(root_states, cfg.depth_at(iterations), deadline)
                backup_start = time.perf_counter()
                self._backup(levels)
                per_level = (time.perf_counter() - backup_start) / len(levels)
                self._backup_s_per_level = 0.5 * (self._backup_s_per_level + per_level)
                simulations += sims_per_iteration
                sim_steps += steps
                deepest = max(deepest, depth)
                if cfg.simulations is not None and simulations >= cfg.simulations:
                    break
                sims_per_iteration = self._batch(deadline, iterations, simulations)
                # stop where not even one level and its backup would finish within the budget
                level_s = LEVEL_MARGIN * self._level_cost.seconds(sims_per_iteration)
                if time.perf_counter() + level_s + 2 * self._backup_s_per_level >= deadline:
                    break
            root_visits = tree["action_visits"][ROOT]
            expanded = root_visits > 0
            root_psi = torch.where(expanded, tree["psi"][ROOT], torch.nan)
            root_q = torch.where(expanded, tree["action_return"][ROOT] / root_visits.clamp(min=1), torch.nan)
            action = int(torch.where(expanded, root_psi, -torch.inf).argmax())
            num_action_nodes = int(tree["num_expanded"][ROOT : tree.num_nodes].sum())
        info = {
            "simulations": simulations,
            "sim_steps": int(sim_steps),
            "max_depth": deepest,
            "tree_nodes": tree.num_nodes - 1,
            "action_nodes": num_action_nodes,
            "iterations": iterations,
            "time_s": time.perf_counter() - start,
            "root_psi": root_psi.tolist(),
            "root_q": root_q.tolist(),
            "root_visits": root_visits.tolist(),
        }
        return action, info

    def root_value(self) -> float:
        """V(root) of the last tree: the log-sum-exp of the root's preferences."""
        if self.tree is None:
            raise RuntimeError("root_value needs a plan first (and a single-process planner: num_workers=1)")
        return float(self._values(torch.tensor([ROOT], device=self.tree.device))[0])

    def _plan_in_workers(self, belief: ParticleBelief, time_budget_s: float, start: float) -> tuple[int, dict]:
        """``plan`` by root parallelisation: every worker process grows its own tree from
        ``belief`` for the budget; the root's action values are combined by visits
        (:func:`~voila.planning.parallel.combine_roots`) and the best one is taken."""
        if belief.particles.device.type != "cpu":
            raise ValueError(f"num_workers > 1 plans on the CPU; the belief is on {belief.particles.device}")
        cfg = self.config
        remaining = time_budget_s - (time.perf_counter() - start)
        infos = self._workers.plan(
            self._worker_key, parallel.worker_configs(cfg, cfg.num_workers), belief, max(remaining, 1e-3)
        )
        visits = torch.tensor([i["root_visits"] for i in infos], dtype=torch.float64)
        root_q = parallel.combine_roots(torch.tensor([i["root_q"] for i in infos], dtype=torch.float64), visits)
        action = int(torch.where(torch.isnan(root_q), -torch.inf, root_q).argmax())
        info = {
            key: sum(i[key] for i in infos)
            for key in ("simulations", "sim_steps", "tree_nodes", "action_nodes", "iterations", "cpu_s")
        }
        info.update(
            max_depth=max(i["max_depth"] for i in infos),
            time_s=time.perf_counter() - start,
            root_q=root_q.tolist(),
            root_visits=visits.sum(dim=0).tolist(),
            workers=cfg.num_workers,
        )
        return action, info

    def _batch(self, deadline: float, iterations: int, done: int) -> int:
        """Simulations of the next iteration (``done`` so far). With a fixed ``simulations``:
        ``num_parallel_sims``, or the rest of the budget if smaller, so that a plan runs exactly
        that many and depends on the seed alone. Otherwise a power of two, at the measured cost
        of a level (:class:`LevelCost`): with ``target_iterations``, the largest batch that lets the
        remaining target iterations fit at the next iteration's depth, between
        ``min_parallel_sims`` and ``max_parallel_sims`` (a cheap model gets larger batches, whose
        operations cost less per simulation; a costly one smaller ones, so that its iterations
        still fit); without, ``num_parallel_sims``. Either way no larger than lets ``MIN_LEVELS``
        levels fit in the time left, and at least 64 (or the least configured batch if smaller)."""
        cfg = self.config
        if cfg.simulations is not None:
            return min(cfg.num_parallel_sims, cfg.simulations - done)
        cost = self._level_cost
        if not cost.measured:
            return cfg.num_parallel_sims
        left_s = max(deadline - time.perf_counter(), 0.0)
        batch = least = cfg.num_parallel_sims
        if cfg.target_iterations is not None:
            least = cfg.min_parallel_sims
            left = max(cfg.target_iterations - iterations, 1)
            fits = cost.largest_batch(left_s / (left * cfg.depth_at(iterations + 1)))
            batch = max(min(fits, cfg.max_parallel_sims), least)
        batch = min(batch, cost.largest_batch(left_s / MIN_LEVELS))
        return max(batch, min(64, least))

    # --- setup ----------------------------------------------------------------------------
    def _check_inputs(self, belief: ParticleBelief, time_budget_s: float) -> None:
        if not isinstance(belief, ParticleBelief):
            raise TypeError(f"belief must be a ParticleBelief, got {type(belief).__name__}")
        if belief.particles.shape[1] != self.world_model.state_dim:
            raise ValueError(
                f"the belief's particles have state_dim {belief.particles.shape[1]} but the world model "
                f"expects {self.world_model.state_dim}"
            )
        if not (isinstance(time_budget_s, (int, float)) and math.isfinite(time_budget_s) and time_budget_s > 0):
            raise ValueError(f"time_budget_s must be a finite number > 0, got {time_budget_s!r}")

    def _measure_model(self, device: torch.device, rows: int = 64) -> None:
        """A first estimate of a descent level's cost: one timed transition, observation and
        likelihood call on ``rows`` states of b_0, taken as proportional to the batch (small calls
        cost more per row, so the estimate errs on the slow side) until the descent times levels."""
        wm = self.world_model
        generator = torch.Generator(device).manual_seed(0)  # its own: no other random stream moves
        with torch.inference_mode(), unchecked():
            states = self.task.sample_initial_states(rows, generator=generator, device=device).to(self.config.dtype)
            actions = torch.zeros(rows, dtype=torch.long, device=device)
            start = time.perf_counter()
            next_states = wm.sample_next_states(states, actions, generator=generator)
            latents = wm.sample_latents(next_states, actions, generator=generator)
            wm.context_log_likelihood(next_states, actions, latents, wm.likelihood_context(next_states, actions))
            self._level_cost.first_guess(rows, time.perf_counter() - start)

    def _prepare(self, device: torch.device) -> BeliefTree:
        """The tree (created once per device, reset otherwise) and the random generator."""
        wm = self.world_model
        if self.tree is None or self.tree.device != device:
            probe = torch.zeros(1, wm.state_dim, dtype=self.config.dtype, device=device)
            probe_action = torch.zeros(1, dtype=torch.long, device=device)
            with unchecked():
                obs_dtype = wm.sample_latents(probe, probe_action).dtype
                self._context_dim = wm.likelihood_context(probe, probe_action).shape[1]
            capacity = max(4 * max(self.config.num_parallel_sims, self.config.max_parallel_sims), INITIAL_TREE_ROWS)
            self._generator = torch.Generator(device).manual_seed(self.config.seed)
            self._closed_logit = torch.tensor(_CLOSED_LOGIT, dtype=self.config.dtype, device=device)
            self._unset_psi = torch.tensor(UNSET_PSI, dtype=self.config.dtype, device=device)
            self.tree = BeliefTree(
                self.num_actions, wm.state_dim, wm.latent_shape, obs_dtype, self.config.dtype, device, capacity,
                self._generator, self.config.leaf_estimate, self._context_dim,
            )
        elif self._fresh_tree:
            self._fresh_tree = False
        else:
            self.tree.reset(self._generator)
        return self.tree

    # --- forward search -------------------------------------------------------------------
    def _leaf_values(self, states: torch.Tensor) -> torch.Tensor:
        """Leaf value of each state: ``[B, S] -> [B]`` float64."""
        if self._heuristic is None:
            return torch.zeros(states.shape[0], dtype=torch.float64, device=states.device)
        return self._heuristic(states).double()

    def _descend(
        self, root_states: torch.Tensor, depth: int, deadline: float
    ) -> tuple[list[torch.Tensor], torch.Tensor, int]:
        """Descend ``depth`` levels from the root with ``root_states [B, S]``.

        Returns the belief nodes visited at each level (``levels[d] [B]`` int64, the sink for
        finished simulations; ``levels[0]`` is the root), the number of transitions taken
        (a 0-d tensor) and the number of levels in which some simulation was active.
        """
        tree = self.tree
        n = root_states.shape[0]
        nodes = torch.full((n,), ROOT, dtype=torch.long, device=tree.device)
        active = torch.ones(n, dtype=torch.bool, device=tree.device)
        tree.add_arrivals(nodes, self._leaf_values(root_states), active)
        states = root_states
        levels = [nodes[:1]]
        steps = torch.zeros((), dtype=torch.long, device=tree.device)
        for _ in range(depth):
            level_start = time.perf_counter()
            steps += active.sum()
            nodes, states, active, num_active = self._step_level(nodes, states, active)
            levels.append(nodes)
            now = time.perf_counter()
            self._level_cost.observe(n, now - level_start)
            if num_active == 0:
                break
            # stop where the next level and the backup of all levels would pass the deadline
            if now + LEVEL_MARGIN * self._level_cost.seconds(n) + (len(levels) + 1) * self._backup_s_per_level >= deadline:
                break
        return levels, steps, len(levels) - 1

    def _sample_actions(self, logits: torch.Tensor) -> torch.Tensor:
        """a ~ softmax(logits ln 2) per row (``logits`` in base 2, :func:`_exp2_shifted`) by inverse
        CDF: ``[B, A] -> [B]`` int64.

        Works on the transposed ``[A, B]`` copy: reductions over a short leading dimension run
        as a few long vector operations, which is markedly faster on CPU than along dim 1.
        """
        columns = transposed(logits)
        weights = _exp2_shifted(columns, columns.amax(dim=0, keepdim=True))
        cumulative = _prefix_sums(weights)
        u = torch.rand(1, logits.shape[0], generator=self._generator, device=logits.device, dtype=logits.dtype)
        # 0/1 floats: a sum over bools converts them to int64 first, a slow copy
        below = torch.lt(cumulative, u * cumulative[-1:], out=torch.empty_like(cumulative))
        return below.sum(dim=0).long().clamp_(max=self.num_actions - 1)

    def _step_level(
        self, nodes: torch.Tensor, states: torch.Tensor, active: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
        """One level for all simulations: act, step, widen (sampling observations for new branches),
        resample, arrive.

        ``nodes [B]`` (belief nodes, the sink where finished), ``states [B, S]``, ``active [B]``
        bool. Returns the children reached ``[B]``, their states ``[B, S]``, which simulations
        go on ``[B]`` and how many do (the simulations come back sorted by action node).
        """
        tree, cfg, wm, task = self.tree, self.config, self.world_model, self.task
        n = nodes.shape[0]
        generator, device = self._generator, nodes.device
        tree.reserve(n)

        # Act from the reference policy softmax(eta Psi(b, .)) over the actions PW opens, then step.
        # Opened actions never backed up at the node are tried first (uniformly among them).
        # (Untried actions hold UNSET_PSI, clamped to _UNTRIED_LOGIT; the closed actions are masked
        # last: an untried action PW has not opened stays closed. The mask is a 0/1 lerp, as
        # opened - rank is an integer: masked_fill_ with a random mask branches per element and
        # costs 10x more on CPU.)
        logits = (tree["psi"].index_select(0, nodes) * self._eta_base2).clamp_(max=_UNTRIED_LOGIT)
        if cfg.k_a < self.num_actions:
            opened = torch.ceil(cfg.k_a * tree["visits"].index_select(0, nodes) ** cfg.alpha_a).clamp_(1, self.num_actions)
            is_open = (opened.to(logits.dtype)[:, None] - tree.action_ranks(nodes)).clamp_(0, 1)
            logits = torch.lerp(self._closed_logit, logits, is_open)
        actions = self._sample_actions(logits)
        next_states = wm.sample_next_states(states, actions, generator=generator)
        rewards, terminal = task.reward_and_terminal(states, actions, next_states)
        going_on = active & ~terminal

        # Group by action node u * A + a, the simulations that go on first within each group (the
        # sort keys in int32 while they fit: sorting them is twice as fast as int64 on CPU).
        key = (nodes * self.num_actions + actions) * 2 + (~going_on).long()
        if tree.capacity * self.num_actions * 2 <= torch.iinfo(torch.int32).max:
            key = key.int()
        key, order = torch.sort(key)
        action_node = (key >> 1).long()
        actions, next_states, rewards, active, going_on = (
            x.index_select(0, order) for x in (actions, next_states, rewards, active, going_on)
        )
        _, group, group_size = torch.unique_consecutive(key, return_inverse=True, return_counts=True)
        group_start = (torch.cumsum(group_size, 0) - group_size).index_select(0, group)
        group_size = group_size.index_select(0, group)
        rank = torch.arange(n, device=device) - group_start
        # Each action node's first position (its going-on and its finished simulations are two
        # groups) counts it at its belief node where it had no visit before.
        first_of_node = torch.ones(n, dtype=torch.bool, device=device)
        torch.ne(action_node[1:], action_node[:-1], out=first_of_node[1:])
        unvisited = tree.flat("action_visits").index_select(0, action_node) == 0
        opened_now = first_of_node & active & unvisited
        tree["num_expanded"].index_add_(0, action_node // self.num_actions, opened_now.view(torch.uint8).to(torch.int16))
        tree.flat("action_visits").index_add_(0, action_node, active.double())
        tree.flat("action_return").index_add_(0, action_node, select(active, rewards, torch.zeros_like(rewards)).double())

        # Progressive widening for every group at once.
        visits = tree.flat("action_visits").index_select(0, action_node)
        old_children = tree.flat("num_children").index_select(0, action_node)
        allowed = torch.ceil(cfg.k_o * _power(visits, cfg.alpha_o)).long()
        widen = torch.minimum((allowed - old_children).clamp(min=0), group_size) * going_on
        creates = rank < widen
        children = old_children + widen
        capacity = tree.flat("child_capacity").index_select(0, action_node)
        moved = torch.nonzero(going_on & (rank == 0) & (children > capacity)).squeeze(1)
        tree.move_child_blocks(action_node.index_select(0, moved), children.index_select(0, moved))
        block_start = tree.flat("child_start").index_select(0, action_node)
        new_ids = tree.num_nodes + torch.cumsum(creates, 0) - 1
        created = torch.nonzero(creates).squeeze(1)
        created_under = action_node.index_select(0, created)
        created_states = next_states.index_select(0, created)
        # A new branch keeps the state that opened it; its observation x ~ Z(s', a) (latent, see
        # WorldModel) is drawn when a simulation first joins it (most branches are never joined).
        tree.new_nodes(created.numel(), created_under, state=created_states, generator=generator)
        slots = (block_start + old_children + rank).index_select(0, created)
        tree.child_pool.index_copy_(0, slots, new_ids.index_select(0, created))
        tree.flat("num_children").index_copy_(0, created_under, children.index_select(0, created))
        pick = (torch.rand(n, generator=generator, device=device) * children).long()
        pick = torch.minimum(pick, (children - 1).clamp(min=0))
        new_branch = pick >= old_children
        creator = (group_start + pick - old_children).clamp(0, n - 1)
        old_child = tree.child_pool.index_select(0, torch.where(new_branch, 0, block_start + pick))
        child = torch.where(new_branch, new_ids.index_select(0, creator), old_child)
        child = torch.where(creates, new_ids, child)
        child = torch.where(going_on, child, SINK)

        # Joining simulations: resample the successor against the branch's observation.
        joins = torch.nonzero(going_on & ~creates).squeeze(1)
        if joins.numel():
            resampled = self._resample(
                joins,
                child.index_select(0, joins),
                actions.index_select(0, joins),
                next_states,
                group_start.index_select(0, joins),
                group_size.index_select(0, joins),
                actions,
            )
            next_states.index_copy_(0, joins, resampled)

        # Arrive: count the visit and fold in the leaf value of the state.
        tree.add_arrivals(child, self._leaf_values(next_states), going_on)
        return child, next_states, going_on, int(going_on.sum())

    def _resample(
        self,
        joins: torch.Tensor,
        branch: torch.Tensor,
        actions: torch.Tensor,
        successors: torch.Tensor,
        group_start: torch.Tensor,
        group_size: torch.Tensor,
        successor_actions: torch.Tensor,
    ) -> torch.Tensor:
        """New successor states of the joining simulations ``joins [J]`` (positions in the batch),
        by conditional sampling-importance-resampling against the branch's observation o.

        Candidates per simulation: the branch's reference state (a draw from the branch posterior
        b(s' | b, a, o)), its own successor and K - 2 successors of its group (``successors [B, S]``
        rows ``group_start .. + group_size``), all three kinds draws of the predictive
        p(s' | b, a) but the first. One is drawn in proportion to exp(l(s', a, o) / lambda)
        (Gumbel-max). With the reference drawn from the posterior, the drawn state is again a
        posterior draw, whatever K (the conditional SIR kernel leaves the posterior invariant).
        Each joined branch's reference state then moves to the draw of one of its joiners, so the
        reference travels over the posterior from one joining to the next instead of pinning every
        arrival to the state that opened the branch. ``-> [J, S]``.

        A branch joined for the first time gets its observation here (:meth:`_observe_branches`).
        Where the world model has a likelihood context (``WorldModel.likelihood_context``: a learned
        l's mu(s', a), two of its three networks), it is computed once per distinct candidate, not
        once per candidate row: for the successors among the candidates (``successor_actions [B]``
        their actions), and for a branch's reference when the branch is first joined; the tree
        keeps it with the reference (``context``) and moves it with it.
        """
        tree, cfg = self.tree, self.config
        num, k = joins.numel(), cfg.num_candidates
        device, generator = joins.device, self._generator
        rows = torch.arange(num, device=device)
        first_joiner = tree.representatives(branch)  # one joiner per distinct branch
        self._observe_branches(branch, actions, first_joiner)
        offsets = torch.rand(num, k - 2, generator=generator, device=device, dtype=torch.float64) * group_size[:, None]
        mates = (group_start[:, None] + offsets.long()).clamp(max=successors.shape[0] - 1)
        candidates = torch.cat(
            [
                tree["state"].index_select(0, branch)[:, None],
                successors.index_select(0, joins)[:, None],
                successors.index_select(0, mates.view(-1)).view(num, k - 2, -1),
            ],
            dim=1,
        )
        observations = tree["obs"].index_select(0, branch).repeat_interleave(k, dim=0)
        candidate_actions = actions.repeat_interleave(k)
        if not self._context_dim:
            log_lik = self.world_model.latent_log_likelihood(candidates.view(num * k, -1), candidate_actions, observations)
        else:
            contexts = self._successor_contexts(successors, successor_actions, torch.cat([joins, mates.view(-1)]))
            candidate_contexts = torch.cat(
                [
                    tree["context"].index_select(0, branch)[:, None],
                    contexts.index_select(0, joins)[:, None],
                    contexts.index_select(0, mates.view(-1)).view(num, k - 2, -1),
                ],
                dim=1,
            )
            log_lik = self.world_model.context_log_likelihood(
                candidates.view(num * k, -1), candidate_actions, observations, candidate_contexts.view(num * k, -1)
            )
        log_lik = log_lik.view(num, k)
        log_weight = torch.nan_to_num(log_lik.to(cfg.dtype), nan=-torch.inf) / cfg.lam
        uniform = torch.rand(num, k, generator=generator, device=device, dtype=cfg.dtype)
        choice = torch.argmax(log_weight - torch.log(-torch.log(uniform)), dim=1)
        drawn = candidates[rows, choice]
        # The branch's new reference: one joiner's draw per branch, its state and its context together.
        keep = torch.nonzero(first_joiner).squeeze(1)
        kept = branch.index_select(0, keep)
        tree["state"].index_copy_(0, kept, drawn.index_select(0, keep))
        if self._context_dim:
            tree["context"].index_copy_(0, kept, candidate_contexts[rows, choice].index_select(0, keep))
        return drawn

    def _successor_contexts(self, successors: torch.Tensor, actions: torch.Tensor, used: torch.Tensor) -> torch.Tensor:
        """The likelihood contexts of the successors ``successors [B, S]`` (actions ``actions [B]``)
        at the batch positions ``used [M]`` (with repeats), each distinct one computed once:
        ``-> [B, C]`` (rows not used left 0)."""
        needed = torch.zeros(successors.shape[0], dtype=torch.bool, device=successors.device)
        needed[used] = True
        distinct = torch.nonzero(needed).squeeze(1)
        contexts = torch.zeros(successors.shape[0], self._context_dim, device=successors.device)
        contexts.index_copy_(0, distinct, self.world_model.likelihood_context(
            successors.index_select(0, distinct), actions.index_select(0, distinct)))
        return contexts

    def _observe_branches(self, branch: torch.Tensor, actions: torch.Tensor, representative: torch.Tensor) -> None:
        """Draw the observation x ~ Z(s', a) of each branch in ``branch [J]`` (with repeats;
        ``actions [J]`` the actions they hang under, ``representative [J]`` bool one position per
        distinct branch, :meth:`BeliefTree.representatives`) that has none yet, from the state that
        opened it (still its reference: only joins move it), and that state's likelihood context
        where the model has one. A branch's observation depends on its opening state alone, so
        drawing it at the first join instead of at the opening is the same draw."""
        tree = self.tree
        pick = torch.nonzero(representative & ~tree["observed"].index_select(0, branch)).squeeze(1)
        if pick.numel():
            new, new_actions = branch.index_select(0, pick), actions.index_select(0, pick)
            states = tree["state"].index_select(0, new)
            tree["obs"].index_copy_(0, new, self.world_model.sample_latents(states, new_actions, generator=self._generator))
            if self._context_dim:
                tree["context"].index_copy_(0, new, self.world_model.likelihood_context(states, new_actions))
            tree["observed"].index_fill_(0, new, True)

    # --- backup ---------------------------------------------------------------------------
    def _log_sum_exp(self, psi: torch.Tensor) -> torch.Tensor:
        """V = (1/eta) log sum_a exp(eta Psi[:, a]): ``[B, A] -> [B]``.

        In base 2 (eta log2(e) Psi, exp2 and log2: ``exp`` costs 2.6x ``exp2`` on CPU), on the
        transposed ``[A, B]`` copy, as in :meth:`_sample_actions` (reductions along a row of 9 are
        slow on CPU); the clamp in ``_exp2_shifted`` keeps exp2 off denormals, where
        ``torch.logsumexp`` is twice as slow."""
        scaled = transposed(psi * self._eta_base2)
        top = scaled.amax(dim=0, keepdim=True)
        return (top[0] + torch.log2(_exp2_shifted(scaled, top).sum(dim=0))) / self._eta_base2

    def _prior(self, nodes: torch.Tensor) -> torch.Tensor:
        """The reference preference H(b) + (1/eta) log pi_0(a | b) = H(b) - log|A| / eta (pi_0
        uniform, H(b) the node's current leaf estimate) in every action's column: ``[B] -> [B, A]``
        (a contiguous copy: operations that broadcast a ``[B, 1]`` column over 9 cost 4-5x the
        same operation on equal shapes on CPU)."""
        prior = self.tree.leaf_estimate(nodes) - self._log_num_actions_over_eta
        return repeated(prior.to(self.config.dtype), self.num_actions)

    def _current_psi(self, nodes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Psi(b, .) of ``nodes [B]`` with every action not yet updated at the reference preference,
        and that reference in every column (:meth:`_prior`): ``-> [B, A], [B, A]``."""
        prior = self._prior(nodes)
        psi = self.tree["psi"].index_select(0, nodes)
        unset = torch.ge(psi, UNSET_PSI / 2, out=torch.empty_like(psi))  # 0/1 in the search dtype
        return torch.lerp(psi, prior, unset), prior

    def _values(self, nodes: torch.Tensor) -> torch.Tensor:
        """V(b) of ``nodes [B] -> [B]``."""
        return self._log_sum_exp(self._current_psi(nodes)[0])

    def _backup(self, levels: list[torch.Tensor]) -> None:
        """The PORPP backup of the visited nodes, bottom-up, level by level.

        ``levels[d] [B_d]``: belief nodes visited at depth d (duplicates and the sink allowed; each
        distinct node is backed up once). Per node: every action enters from the reference
        preference H(b) - log|A| / eta until its first update (so the order in which actions were
        first tried does not matter); Psi(b, a) <- Psi(b, a) - V(b) + Q(b, a) for every expanded a,
        unexpanded actions stay at the reference, V(b) is recomputed, and the parent's
        sum_o N(o) V(o) is corrected by the change of N(b) V(b).
        """
        tree, gamma = self.tree, self.gamma
        for nodes in reversed(levels):
            nodes = self._distinct(nodes)
            action_visits = tree["action_visits"].index_select(0, nodes)
            expanded = action_visits.clamp(max=1).to(self.config.dtype)
            psi, prior = self._current_psi(nodes)
            # Q in the search dtype (float64 division is 4x slower); the running sums stay float64.
            q = tree["action_return"].index_select(0, nodes).to(self.config.dtype) / action_visits.to(
                self.config.dtype
            ).clamp_(min=1)
            updated = psi - self._log_sum_exp(psi)[:, None] + q
            tree["psi"].index_copy_(0, nodes, torch.lerp(self._unset_psi, updated, expanded))
            value = self._log_sum_exp(torch.lerp(prior, updated, expanded))
            if self.config.partial_value == "leaf":  # H(b) until every action of b has been tried
                all_tried = torch.eq(tree["num_expanded"].index_select(0, nodes), self.num_actions, out=torch.empty_like(value))
                value = torch.lerp(prior[:, 0] + self._log_num_actions_over_eta, value, all_tried)
            weighted = tree["visits"].index_select(0, nodes) * value.double()
            delta = weighted - tree["weighted_value"].index_select(0, nodes)
            tree.flat("action_return").index_add_(0, tree["parent"].index_select(0, nodes), gamma * delta)
            tree["weighted_value"].index_copy_(0, nodes, weighted)

    def _distinct(self, nodes: torch.Tensor) -> torch.Tensor:
        """The distinct node ids of ``nodes [B]`` other than the sink, in no particular order.

        One position stands for its duplicates (:meth:`BeliefTree.representatives`, no sort needed)."""
        keep = self.tree.representatives(nodes) & (nodes != SINK)
        return nodes.index_select(0, torch.nonzero(keep).squeeze(1))


class LevelCost:
    """A descent level's wall-clock time for a batch of n simulations, from the last ``window``
    levels (recent ones only: the machine's load changes), each size by the median of its levels.

    On the CPU a level's operations cost a few microseconds each whatever their size, so small
    batches cost more per simulation than large ones: a cost per simulation taken from them would
    shrink the next batch further, and from there the batch would not grow back. Batches are
    therefore sized at the cost per simulation of the largest size among the recent levels
    (:meth:`largest_batch`; growth past it is judged proportionally, which errs on the safe
    side), while the time of a level of a size timed recently is that size's own median
    (:meth:`seconds`, for the deadline)."""

    def __init__(self, window: int = 60):
        self._recent: deque[tuple[int, float]] = deque(maxlen=window)  # (batch, seconds) of the last levels
        self._median: dict[int, float] = {}  # batch size -> median seconds among the recent levels
        self._per_sim: float | None = None  # seconds per simulation at the largest recent size

    @property
    def measured(self) -> bool:
        return self._per_sim is not None

    def first_guess(self, n: int, seconds: float) -> None:
        """A prior estimate (``seconds`` for n simulations, proportional), until a level is timed."""
        if not self._recent:
            self._per_sim = seconds / n

    def observe(self, n: int, seconds: float) -> None:
        """One level of n simulations took ``seconds``."""
        self._recent.append((n, seconds))
        by_size: dict[int, list[float]] = {}
        for size, t in self._recent:
            by_size.setdefault(size, []).append(t)
        self._median = {size: statistics.median(times) for size, times in by_size.items()}
        largest = max(self._median)
        self._per_sim = self._median[largest] / largest

    def seconds(self, n: int) -> float:
        """The estimated time of a level of n simulations."""
        return self._median.get(n, (self._per_sim or 0.0) * n)

    def largest_batch(self, budget_s: float) -> int:
        """The largest power of two n whose level fits in ``budget_s`` (1 where none does)."""
        return _power_of_two_at_most(budget_s / (self._per_sim or 1e-12))


_UNTRIED_LOGIT = 1e4  # eta log2(e) Psi of an opened action not yet tried at a node: far above any preference
_CLOSED_LOGIT = -1e30  # eta log2(e) Psi of an action action widening has not opened (weight 2^-115 of the largest, as -inf's in _exp2_shifted)


def _prefix_sums(x: torch.Tensor) -> torch.Tensor:
    """The cumulative sums of ``x [A, B]`` along dim 0, in place: row by row for a few rows on the
    CPU (``torch.cumsum`` along a short leading dimension scans each column alone, 2-3x slower
    at 9 x 8,192), ``torch.cumsum`` otherwise."""
    if x.device.type != "cpu" or x.shape[0] > 16:
        return torch.cumsum(x, dim=0)
    for row in range(1, x.shape[0]):
        x[row].add_(x[row - 1])
    return x


def _power(x: torch.Tensor, exponent: float) -> torch.Tensor:
    """``x ** exponent``, as two square roots where the exponent is 1/4 (on CPU, float64 ``pow``
    costs 2.5x as much; square roots are exact at perfect fourth powers, where ceil needs it)."""
    return x.sqrt().sqrt_() if exponent == 0.25 else x**exponent


def _power_of_two_at_most(x: float) -> int:
    """The largest power of two <= x (1 for x < 2)."""
    return 1 << (max(int(x), 1).bit_length() - 1)


def _exp2_shifted(x: torch.Tensor, top: torch.Tensor) -> torch.Tensor:
    """2^(x - top) with the exponent clamped at -115 (about e^-80): terms below that relative to the
    largest do not count, and the clamp keeps exp2 off the (very slow, on CPU) denormal range."""
    return torch.exp2((x - top).clamp_(min=-115.0))
