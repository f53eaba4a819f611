"""VOPP: the vectorized online POMDP planner, with progressive widening for continuous observations.

The method (the paper's sections "Online POMDP Planning" and "Online belief-space planning"),
built on Partially Observable Reference Policy Programming (PORPP). Symbols:

- Psi(b, a): preferences over belief-action pairs; eta > 0 the temperature.
- V(b) = (1/eta) log sum_a exp(eta Psi(b, a)), a log-sum-exp over all |A| actions. Actions not
  yet expanded at b count with the prior preference H(b) + (1/eta) log pi_0(a) = H(b) - log|A| / eta
  (pi_0 uniform, H(b) the node's leaf estimate), so a node with no expanded action is worth
  exactly H(b).
- In the tree, actions are sampled from the reference policy softmax(eta Psi(b, .)); at the
  root the planner acts argmax_a Psi(root, a) over the expanded actions.
- Backup (PORPP): Psi(b, a) <- Psi(b, a) - V(b) + Q(b, a), with
  Q(b, a) = C(a) / N(a) + gamma sum_o (N(o) / N(a)) V(o): C(a) the sum of immediate rewards,
  N(a) the visits (terminated simulations included, contributing zero continuation), N(o) the
  arrivals at observation child o. Then V(b) is recomputed.
- Progressive widening (PW) with k_o, alpha_o > 0: an action node gets a new observation branch,
  made from a newly sampled observation, while |C(a)| < k_o N(a)^alpha_o; otherwise the
  simulation joins an existing branch, chosen uniformly. A joining simulation's successor state
  is replaced by a draw among K candidates (the branch's reference state, i.e. the state that
  produced its observation, the simulation's own successor, and K - 2 successors of the same
  action node's group), weighted by exp(l(s', a, o_branch) / lambda), l the world model's
  ``log_likelihood``. Keeping the reference state as a candidate (a conditional-SMC move) makes
  the draw consistent with the branch even where its observation is very informative.

Each iteration draws ``num_parallel_sims`` root states from the particle belief and descends
level by level for all of them at once; simulations are grouped by their action node with one
sort per level and the PW decisions of all groups are taken together (a group of m arrivals at
a node with N(a) visits after them and C0 children creates min(m, max(0, ceil(k_o N(a)^alpha_o)
- C0)) branches, the first ones of the group; the rest join uniformly among all its branches,
old and new). After the descent the visited nodes are backed up bottom-up, level by level. The
depth of an iteration t = 1, 2, ... is min(int(depth_beta * t^depth_alpha + 1), max_depth).

Leaf valuation: a state arriving at a node is valued by the task's ``heuristic_value`` (or 0
when the task has none, or with ``leaf_value="zero"``); H(b) is the mean over arrivals. There
is no rollout: the prior of unexpanded actions carries H(b) into V(b).

Tensor layout and reuse: the tree lives in :class:`~voila.planning.tree.BeliefTree` tables that
grow by doubling and are reused from one ``plan`` call to the next. Finished simulations stay in
the batch, parked at the sink node (fixed shapes); node indices are int64. Two places take a
compacted subset instead of a fixed-shape mask, on purpose: the rows of newly created nodes
(written as one contiguous slice) and the joining simulations' resampling (K likelihood
evaluations each, which would be wasted on the creators, the majority at deep levels).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import torch

from voila.belief import ParticleBelief
from voila.planning.base import Planner
from voila.planning.tree import ROOT, SINK, BeliefTree
from voila.pomdp import Task, WorldModel, unchecked


@dataclass(frozen=True)
class VOPPConfig:
    """Options of :class:`VOPP` (symbols as in the module docstring)."""

    eta: float = 2.0  # eta: temperature of the reference policy softmax(eta Psi) and of V
    gamma: float | None = None  # discount; None takes the task's
    num_parallel_sims: int = 16384  # simulations descended together in each iteration
    max_depth: int = 40  # deepest level an iteration may reach
    depth_beta: float = 4.0  # depth schedule: depth_t = min(int(beta * t^alpha + 1), max_depth)
    depth_alpha: float = 1.0  # exponent of the depth schedule
    k_o: float = 1.0  # k_o: PW allows |C(a)| < k_o N(a)^alpha_o observation branches
    alpha_o: float = 0.5  # alpha_o: PW exponent
    lam: float = 1.0  # lambda: temperature dividing log-likelihoods when resampling at a branch
    num_candidates: int = 4  # K >= 2: candidate successor states per joining simulation
    leaf_value: str = "heuristic"  # "heuristic" (the task's, 0 if it has none) or "zero"
    max_simulations: int | None = None  # stop after this many simulations (None: time budget only)
    device: str | None = None  # torch device of the search; None: the belief's device
    dtype: torch.dtype = torch.float32  # float dtype of states, preferences and values
    seed: int = 0  # seed of the planner's random generator

    def __post_init__(self):
        checks = [
            (self.eta > 0, f"eta must be > 0, got {self.eta}"),
            (self.gamma is None or 0 <= self.gamma <= 1, f"gamma must be in [0, 1], got {self.gamma}"),
            (self.num_parallel_sims >= 1, f"num_parallel_sims must be >= 1, got {self.num_parallel_sims}"),
            (self.max_depth >= 1, f"max_depth must be >= 1, got {self.max_depth}"),
            (self.depth_beta > 0 and self.depth_alpha >= 0, "depth_beta must be > 0 and depth_alpha >= 0"),
            (self.k_o > 0 and self.alpha_o > 0, f"k_o and alpha_o must be > 0, got {self.k_o}, {self.alpha_o}"),
            (self.lam > 0, f"lambda must be > 0, got {self.lam}"),
            (self.num_candidates >= 2, f"num_candidates must be >= 2, got {self.num_candidates}"),
            (self.leaf_value in ("heuristic", "zero"), f"leaf_value must be 'heuristic' or 'zero', got {self.leaf_value!r}"),
            (self.max_simulations is None or self.max_simulations >= 1, "max_simulations must be >= 1 or None"),
            (self.dtype.is_floating_point, f"dtype must be a float dtype, got {self.dtype}"),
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
    ``time_s`` and ``root_psi`` (Psi(root, .), NaN for unexpanded actions).
    """

    def __init__(self, task: Task, world_model: WorldModel, config: VOPPConfig = VOPPConfig()):
        if task.num_actions != world_model.num_actions:
            raise ValueError(
                f"the task has {task.num_actions} actions but the world model {world_model.num_actions}"
            )
        self.task, self.world_model, self.config = task, world_model, config
        self.num_actions = world_model.num_actions
        self.gamma = task.discount if config.gamma is None else config.gamma
        use_heuristic = config.leaf_value == "heuristic" and callable(getattr(task, "heuristic_value", None))
        self._heuristic = task.heuristic_value if use_heuristic else None
        self.tree: BeliefTree | None = None
        self._generator: torch.Generator | None = None
        self._backup_s_per_level = 0.0  # running estimate, to stop the descent in time

    # --- public API -----------------------------------------------------------------------
    def plan(self, belief: ParticleBelief, time_budget_s: float) -> tuple[int, dict]:
        start = time.perf_counter()
        self._check_inputs(belief, time_budget_s)
        cfg = self.config
        device = torch.device(cfg.device) if cfg.device is not None else belief.particles.device
        if belief.particles.device != device:
            belief = belief.to(device)
        tree = self._prepare(device, belief.particles.dtype)
        deadline = start + time_budget_s
        sims_per_iteration = cfg.num_parallel_sims
        iterations = simulations = 0
        sim_steps = torch.zeros((), dtype=torch.long, device=device)
        deepest = 0
        with torch.no_grad(), unchecked():
            while True:
                iterations += 1
                root_states = belief.sample(sims_per_iteration, self._generator).to(cfg.dtype)
                levels, steps, depth = self._descend(root_states, cfg.depth_at(iterations), deadline)
                backup_start = time.perf_counter()
                self._backup(levels)
                per_level = (time.perf_counter() - backup_start) / len(levels)
                self._backup_s_per_level = 0.5 * (self._backup_s_per_level + per_level)
                simulations += sims_per_iteration
                sim_steps += steps
                deepest = max(deepest, depth)
                if time.perf_counter() >= deadline:
                    break
                if cfg.max_simulations is not None and simulations >= cfg.max_simulations:
                    break
            action_nodes = tree.belief["action_node"][ROOT]
            expanded = action_nodes >= 0
            root_psi = torch.where(expanded, tree.belief["psi"][ROOT], torch.nan)
            action = int(torch.where(expanded, root_psi, -torch.inf).argmax())
        info = {
            "simulations": simulations,
            "sim_steps": int(sim_steps),
            "max_depth": deepest,
            "tree_nodes": tree.num_belief - 1,
            "action_nodes": tree.num_action - 1,
            "iterations": iterations,
            "time_s": time.perf_counter() - start,
            "root_psi": root_psi.tolist(),
        }
        return action, info

    def root_value(self) -> float:
        """V(root) of the last tree: the log-sum-exp of the root's preferences."""
        return float(self._values(torch.tensor([ROOT], device=self.tree.device))[0])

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

    def _prepare(self, device: torch.device, particle_dtype: torch.dtype) -> BeliefTree:
        """The tree (created once per device, reset otherwise) and the random generator."""
        wm = self.world_model
        if self.tree is None or self.tree.device != device:
            probe = torch.zeros(1, wm.state_dim, dtype=self.config.dtype, device=device)
            with unchecked():
                obs_dtype = wm.sample_observations(probe, torch.zeros(1, dtype=torch.long, device=device)).dtype
            capacity = 4 * self.config.num_parallel_sims
            self.tree = BeliefTree(
                self.num_actions, wm.state_dim, wm.obs_shape, obs_dtype, self.config.dtype, device, capacity
            )
            self._generator = torch.Generator(device).manual_seed(self.config.seed)
        else:
            self.tree.reset()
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
        b = tree.belief
        n = root_states.shape[0]
        b["visits"][ROOT] += n
        b["heuristic_sum"][ROOT] += self._leaf_values(root_states).sum()
        nodes = torch.full((n,), ROOT, dtype=torch.long, device=tree.device)
        active = torch.ones(n, dtype=torch.bool, device=tree.device)
        states = root_states
        levels = [nodes[:1]]
        steps = torch.zeros((), dtype=torch.long, device=tree.device)
        for level in range(depth):
            steps += active.sum()
            nodes, states, active, num_active = self._step_level(nodes, states, active)
            levels.append(nodes)
            if num_active == 0:
                break
            if time.perf_counter() + (len(levels) + 1) * self._backup_s_per_level >= deadline:
                break
        return levels, steps, len(levels) - 1

    def _sample_actions(self, logits: torch.Tensor) -> torch.Tensor:
        """a ~ softmax(logits) per row by inverse CDF: ``[B, A] -> [B]`` int64."""
        weights = torch.exp(logits - logits.amax(dim=1, keepdim=True))
        cumulative = torch.cumsum(weights, dim=1)
        u = torch.rand(logits.shape[0], 1, generator=self._generator, device=logits.device, dtype=logits.dtype)
        return (cumulative < u * cumulative[:, -1:]).sum(dim=1).clamp_(max=self.num_actions - 1)

    def _prior(self, nodes: torch.Tensor) -> torch.Tensor:
        """Preference of an unexpanded action, H(b) - log|A| / eta: ``[B] -> [B]``."""
        return self.tree.leaf_estimate(nodes) - math.log(self.num_actions) / self.config.eta

    def _step_level(
        self, nodes: torch.Tensor, states: torch.Tensor, active: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
        """One level for all simulations: act, step, widen, resample, arrive.

        ``nodes [B]`` (belief nodes, the sink where finished), ``states [B, S]``, ``active [B]``
        bool. Returns the children reached ``[B]``, their states ``[B, S]``, which simulations
        go on ``[B]`` and how many do (the simulations come back sorted by action node).
        """
        tree, cfg, wm, task = self.tree, self.config, self.world_model, self.task
        b, a = tree.belief, tree.action
        n, num_actions = nodes.shape[0], self.num_actions
        generator, device = self._generator, nodes.device
        tree.reserve(n, n)

        # Act from the reference policy softmax(eta Psi_eff(b, .)), then step the model.
        action_rows = b["action_node"][nodes]
        prior = self._prior(nodes)
        logits = torch.where(action_rows >= 0, b["psi"][nodes], prior[:, None]) * cfg.eta
        actions = self._sample_actions(logits)
        next_states = wm.sample_next_states(states, actions, generator=generator)
        rewards = task.reward(states, actions, next_states)
        going_on = active & ~task.is_terminal(next_states)
        observations = wm.sample_observations(next_states, actions, generator=generator)

        # Group by action node (b, a), the simulations that go on first within each group.
        key, order = torch.sort((nodes * num_actions + actions) * 2 + (~going_on).long())
        nodes, actions, prior = nodes[order], actions[order], prior[order]
        next_states, observations = next_states[order], observations[order]
        rewards, active, going_on = rewards[order], active[order], going_on[order]
        position = torch.arange(n, device=device)
        _, action_group, action_group_size = torch.unique_consecutive(key >> 1, return_inverse=True, return_counts=True)
        action_group_start = (torch.cumsum(action_group_size, 0) - action_group_size)[action_group]
        _, group, group_size = torch.unique_consecutive(key, return_inverse=True, return_counts=True)
        group_start = (torch.cumsum(group_size, 0) - group_size)[group]
        group_size = group_size[group]
        rank = position - group_start

        # Expand (b, a) where it is new: one action node per group.
        action_node = b["action_node"][nodes, actions]
        fresh = action_node < 0
        opens = fresh & (position == action_group_start)
        num_opened = int(opens.sum())
        if num_opened:
            opened_ids = tree.num_action + torch.cumsum(opens, 0) - 1
            action_node = torch.where(fresh, opened_ids[action_group_start], action_node)
            tree.new_action_nodes(num_opened)
            b["action_node"][nodes, actions] = action_node
            b["psi"][nodes, actions] = torch.where(fresh, prior, b["psi"][nodes, actions])
        a["visits"].index_add_(0, action_node, active.long())
        a["reward_sum"].index_add_(0, action_node, torch.where(active, rewards, 0).double())

        # Progressive widening for every group at once.
        visits = a["visits"][action_node]
        old_children = a["num_children"][action_node]
        allowed = torch.ceil(cfg.k_o * visits.double() ** cfg.alpha_o).long()
        widen = torch.minimum((allowed - old_children).clamp(min=0), group_size)
        widen = torch.where(going_on, widen, 0)
        creates = rank < widen
        children = old_children + widen
        moves = going_on & (rank == 0) & (children > a["child_capacity"][action_node])
        moved = torch.nonzero(moves).squeeze(1)
        tree.move_child_blocks(action_node[moved], children[moved])
        block_start = a["child_start"][action_node]
        created = torch.nonzero(creates).squeeze(1)
        num_created = created.numel()
        new_ids = tree.num_belief + torch.cumsum(creates, 0) - 1
        tree.new_belief_nodes(
            num_created, action_node[created], observations[created], next_states[created]
        )
        tree.child_pool[block_start[created] + old_children[created] + rank[created]] = new_ids[created]
        a["num_children"][action_node[created]] = children[created]
        pick = (torch.rand(n, generator=generator, device=device) * children).long()
        pick = torch.minimum(pick, (children - 1).clamp(min=0))
        new_branch = pick >= old_children
        creator = (group_start + pick - old_children).clamp(0, n - 1)
        pool_slot = torch.where(new_branch, 0, block_start + pick)
        child = torch.where(new_branch, new_ids[creator], tree.child_pool[pool_slot])
        child = torch.where(creates, new_ids, child)
        child = torch.where(going_on, child, SINK)

        # Joining simulations: resample the successor against the branch's observation.
        joins = torch.nonzero(going_on & ~creates).squeeze(1)
        if joins.numel():
            next_states[joins] = self._resample(
                joins, child[joins], actions[joins], next_states, group_start[joins], group_size[joins]
            )

        # Arrive: count the visit and add the leaf value of the state.
        b["visits"].index_add_(0, child, going_on.long())
        b["heuristic_sum"].index_add_(0, child, torch.where(going_on, self._leaf_values(next_states), 0.0))
        return child, next_states, going_on, int(going_on.sum())

    def _resample(
        self,
        joins: torch.Tensor,
        branch: torch.Tensor,
        actions: torch.Tensor,
        successors: torch.Tensor,
        group_start: torch.Tensor,
        group_size: torch.Tensor,
    ) -> torch.Tensor:
        """New successor states of the joining simulations ``joins [J]`` (positions in the batch).

        Candidates per simulation: the branch's reference state, its own successor and K - 2
        successors of its group (``successors [B, S]`` rows ``group_start .. + group_size``), drawn
        by Gumbel-max on log-likelihood / lambda against the branch's observation. ``-> [J, S]``.
        """
        tree, cfg = self.tree, self.config
        num, k = joins.numel(), cfg.num_candidates
        device = joins.device
        mates = group_start[:, None] + (
            torch.rand(num, k - 2, generator=self._generator, device=device) * group_size[:, None]
        ).long().clamp(max=successors.shape[0] - 1)
        candidates = torch.cat(
            [tree.belief["state"][branch][:, None], successors[joins][:, None], successors[mates]], dim=1
        )
        observations = tree.belief["obs"][branch]
        flat_obs = observations.repeat_interleave(k, dim=0)
        log_lik = self.world_model.log_likelihood(
            candidates.reshape(num * k, -1), actions.repeat_interleave(k), flat_obs
        ).view(num, k)
        log_lik = torch.nan_to_num(log_lik.to(cfg.dtype), nan=-torch.inf)
        gumbel = -torch.log(-torch.log(torch.rand(num, k, generator=self._generator, device=device, dtype=cfg.dtype)))
        choice = torch.argmax(log_lik / cfg.lam + gumbel, dim=1)
        return candidates[torch.arange(num, device=device), choice]

    # --- backup ---------------------------------------------------------------------------
    def _values(self, nodes: torch.Tensor, psi: torch.Tensor | None = None) -> torch.Tensor:
        """V(b) = (1/eta) logsumexp(eta Psi_eff(b, .)): ``[B] -> [B]`` (Psi_eff given or read)."""
        if psi is None:
            psi = self._effective_psi(nodes)
        return torch.logsumexp(psi * self.config.eta, dim=1) / self.config.eta

    def _effective_psi(self, nodes: torch.Tensor) -> torch.Tensor:
        """Psi(b, .) with the prior in place of unexpanded actions: ``[B] -> [B, A]``."""
        b = self.tree.belief
        expanded = b["action_node"][nodes] >= 0
        return torch.where(expanded, b["psi"][nodes], self._prior(nodes)[:, None])

    def _backup(self, levels: list[torch.Tensor]) -> None:
        """The PORPP backup of the visited nodes, bottom-up, level by level.

        ``levels[d] [B_d]``: belief nodes visited at depth d (duplicates and the sink allowed).
        Per node: Psi(b, a) <- Psi(b, a) - V(b) + Q(b, a) for every expanded a, V(b) recomputed,
        and the parent's sum_o N(o) V(o) corrected by the change of N(b) V(b).
        """
        tree, gamma = self.tree, self.gamma
        b, a = tree.belief, tree.action
        for nodes in reversed(levels):
            action_rows = b["action_node"][nodes]
            expanded = action_rows >= 0
            safe_rows = action_rows.clamp(min=0)
            visits = a["visits"][safe_rows].clamp(min=1)
            q = ((a["reward_sum"][safe_rows] + gamma * a["child_value_sum"][safe_rows]) / visits).to(tree.dtype)
            prior = self._prior(nodes)[:, None]
            psi = torch.where(expanded, b["psi"][nodes], prior)
            old_value = self._values(nodes, psi)
            psi = torch.where(expanded, psi - old_value[:, None] + q, prior)
            value = self._values(nodes, psi)
            b["psi"][nodes] = psi
            weighted = b["visits"][nodes] * value.double()
            # One correction per distinct node: the position that wins a scatter to the node's
            # scratch cell stands for all its duplicates.
            position = torch.arange(nodes.shape[0], device=nodes.device)
            b["scratch"][nodes] = position
            distinct = (b["scratch"][nodes] == position) & (nodes != SINK)
            delta = torch.where(distinct, weighted - b["weighted_value"][nodes], 0.0)
            a["child_value_sum"].index_add_(0, b["parent"][nodes], delta)
            b["weighted_value"][nodes] = weighted
