"""The belief tree of VOPP as preallocated tensor tables.

Two kinds of nodes, each a set of rows in tables that grow by doubling and are reused from one
``plan`` call to the next (:meth:`BeliefTree.reset` only rewinds the row counters):

Belief nodes ``u`` (row 0 is a sink that absorbs the writes of finished simulations, row 1 is
the root). With ``Nb`` the capacity, ``A`` the number of actions, ``S`` the state size:

- ``visits [Nb]`` int64: N(b), the simulations that arrived at the node.
- ``heuristic_sum [Nb]`` float64: the sum of the leaf values of the states that arrived;
  H(b) = heuristic_sum / visits is the node's leaf estimate.
- ``weighted_value [Nb]`` float64: N(b) V(b) as last added into the parent's ``child_value_sum``.
- ``parent [Nb]`` int64: the action node the node hangs under (the sink for the root).
- ``obs [Nb, *obs_shape]``: the observation of the branch; ``state [Nb, S]``: the successor state
  that produced it (the branch's reference particle).
- ``psi [Nb, A]``: the preferences Psi(b, a); only entries of expanded actions are meaningful.
- ``action_node [Nb, A]`` int64: the action node of (b, a), -1 while (b, a) is not expanded.
- ``scratch [Nb]`` int64: work space of the backup (which position stands for a node).

Action nodes ``f`` (row 0 is the sink):

- ``visits [Na]`` int64: N(a); ``reward_sum [Na]`` float64: C(a), the sum of immediate rewards.
- ``child_value_sum [Na]`` float64: sum over observation children o of N(o) V(o), kept up to date
  incrementally by the backup (float64, so the running sums do not drift).
- ``num_children [Na]`` int64: |C(a)|; ``child_start [Na]``, ``child_capacity [Na]`` int64: the
  block of ``child_pool`` that lists the children (block sizes are powers of two; a full block is
  moved to one twice as large, so every insertion is amortised O(1)).

``child_pool [P]`` int64: belief-node ids, children of each action node contiguous in its block.
All indices are int64.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

SINK = 0  # row of the sink belief node and of the sink action node
ROOT = 1  # row of the root belief node


class BeliefTree:
    """Tensor tables of a belief tree (see the module docstring for every table and shape)."""

    def __init__(
        self,
        num_actions: int,
        state_dim: int,
        obs_shape: Sequence[int],
        obs_dtype: torch.dtype,
        dtype: torch.dtype,
        device: torch.device,
        capacity: int = 1 << 14,
    ):
        self.num_actions, self.device, self.dtype = num_actions, device, dtype
        f64, i64 = torch.float64, torch.long
        self._belief_specs = {
            "visits": ((), i64),
            "heuristic_sum": ((), f64),
            "weighted_value": ((), f64),
            "parent": ((), i64),
            "obs": (tuple(obs_shape), obs_dtype),
            "state": ((state_dim,), dtype),
            "psi": ((num_actions,), dtype),
            "action_node": ((num_actions,), i64),
            "scratch": ((), i64),
        }
        self._action_specs = {
            "visits": ((), i64),
            "reward_sum": ((), f64),
            "child_value_sum": ((), f64),
            "num_children": ((), i64),
            "child_start": ((), i64),
            "child_capacity": ((), i64),
        }
        self.belief = {k: torch.empty((capacity, *s), dtype=t, device=device) for k, (s, t) in self._belief_specs.items()}
        self.action = {k: torch.empty((capacity, *s), dtype=t, device=device) for k, (s, t) in self._action_specs.items()}
        self.child_pool = torch.empty(4 * capacity, dtype=i64, device=device)
        self.reset()

    # --- counters -------------------------------------------------------------------------
    def reset(self) -> None:
        """Empty the tree (keeping its buffers): only the sink rows and a fresh root remain."""
        self.num_belief = 0
        self.num_action = 0
        self.pool_used = 0
        self.new_belief_nodes(2, parent=torch.zeros(2, dtype=torch.long, device=self.device))
        self.new_action_nodes(1)
        # The sink belief node's actions all lead to the sink action node, so that finished
        # simulations parked there never expand anything.
        self.belief["action_node"][SINK] = SINK

    # --- growth ---------------------------------------------------------------------------
    @staticmethod
    def _grow(tables: dict[str, torch.Tensor], used: int, needed: int) -> None:
        capacity = next(iter(tables.values())).shape[0]
        if needed <= capacity:
            return
        while capacity < needed:
            capacity *= 2
        for name, old in tables.items():
            new = torch.empty((capacity, *old.shape[1:]), dtype=old.dtype, device=old.device)
            new[:used].copy_(old[:used])
            tables[name] = new

    def reserve(self, belief_rows: int, action_rows: int) -> None:
        """Make room for ``belief_rows`` more belief nodes and ``action_rows`` more action nodes."""
        self._grow(self.belief, self.num_belief, self.num_belief + belief_rows)
        self._grow(self.action, self.num_action, self.num_action + action_rows)

    def reserve_pool(self, slots: int) -> None:
        """Make room for ``slots`` more entries in the child pool."""
        pool = {"pool": self.child_pool}
        self._grow(pool, self.pool_used, self.pool_used + slots)
        self.child_pool = pool["pool"]

    # --- inserts --------------------------------------------------------------------------
    def new_belief_nodes(
        self,
        n: int,
        parent: torch.Tensor,
        obs: torch.Tensor | None = None,
        state: torch.Tensor | None = None,
    ) -> slice:
        """Append ``n`` empty belief nodes under action nodes ``parent [n]``; returns their rows.

        ``obs [n, *obs_shape]`` and ``state [n, S]`` are the branch observations and the states that
        produced them (left unset for the sink and the root).
        """
        self.reserve(n, 0)
        rows = slice(self.num_belief, self.num_belief + n)
        b = self.belief
        b["visits"][rows] = 0
        b["heuristic_sum"][rows] = 0.0
        b["weighted_value"][rows] = 0.0
        b["parent"][rows] = parent
        b["action_node"][rows] = -1
        b["psi"][rows] = 0.0
        if obs is not None:
            b["obs"][rows] = obs
        if state is not None:
            b["state"][rows] = state
        self.num_belief += n
        return rows

    def new_action_nodes(self, n: int) -> slice:
        """Append ``n`` action nodes with no visits and no children; returns their rows."""
        self.reserve(0, n)
        rows = slice(self.num_action, self.num_action + n)
        for name in ("visits", "reward_sum", "child_value_sum", "num_children", "child_start", "child_capacity"):
            self.action[name][rows] = 0
        self.num_action += n
        return rows

    def move_child_blocks(self, nodes: torch.Tensor, needed: torch.Tensor) -> None:
        """Give action nodes ``nodes [G]`` (distinct) blocks of at least ``needed [G]`` child slots.

        Each node gets a fresh block whose size is the power of two >= max(needed, 4) at the end of
        the pool; its current children are copied over. ``G`` may be 0.
        """
        if nodes.numel() == 0:
            return
        a = self.action
        capacity = torch.exp2(torch.ceil(torch.log2(needed.clamp(min=4).double()))).long()
        capacity = torch.where(capacity < needed, capacity * 2, capacity)  # guard against rounding
        offsets = torch.cumsum(capacity, 0)
        total = int(offsets[-1])
        self.reserve_pool(total)
        starts = self.pool_used + offsets - capacity
        count = a["num_children"][nodes]
        moved = int(count.sum())
        if moved:
            owner = torch.repeat_interleave(torch.arange(nodes.numel(), device=self.device), count, output_size=moved)
            within = torch.arange(moved, device=self.device) - (torch.cumsum(count, 0) - count)[owner]
            self.child_pool[starts[owner] + within] = self.child_pool[a["child_start"][nodes][owner] + within]
        a["child_start"][nodes] = starts
        a["child_capacity"][nodes] = capacity
        self.pool_used += total

    # --- derived quantities ---------------------------------------------------------------
    def leaf_estimate(self, nodes: torch.Tensor) -> torch.Tensor:
        """H(b) = mean leaf value of the states that arrived at ``nodes [B]``: ``-> [B]`` (dtype)."""
        b = self.belief
        return (b["heuristic_sum"][nodes] / b["visits"][nodes].clamp(min=1)).to(self.dtype)
