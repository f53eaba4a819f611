"""The belief tree of VOPP as preallocated tensor tables.

One row per belief node ``u``; the action nodes (u, a) are the ``A`` columns of the row (an action
node exists, is *expanded*, once it has a visit), addressed by the flat int64 id ``u * A + a``.
Tables grow by doubling and are reused from one ``plan`` call to the next (:meth:`BeliefTree.reset`
only rewinds the counters and clears the rows it hands out again). Row 0 is a sink that absorbs
the writes of finished simulations; row 1 is the root. With ``Nb`` the capacity, ``A`` the number
of actions and ``S`` the state size:

Belief nodes:

- ``visits [Nb]`` float64: N(b), the simulations that arrived at the node (integer-valued).
- ``leaf_total [Nb]`` float64: the leaf values of the states that arrived, combined as the leaf
  estimate H(b) needs: their minimum (``leaf_estimate="min"``: H(b) = leaf_total, +inf before
  the first arrival) or their sum (``"mean"``: H(b) = leaf_total / visits; ``"mean_minus_sd"``:
  H(b) = mean - sd, sd the sample standard deviation (n - 1 in the denominator, 0 for one arrival)).
- ``leaf_square [Nb]`` float64: the sum of the squared leaf values (``"mean_minus_sd"`` only).
- ``weighted_value [Nb]`` float64: N(b) V(b) as last added into the parent's ``action_return``.
- ``parent [Nb]`` int64: flat id of the action node the node hangs under (the sink's for the root).
- ``state [Nb, S]``: the branch's reference particle (first the successor state that opened the
  branch); ``obs [Nb, *latent_shape]``: the branch's latent observation, drawn from the opening
  state (``WorldModel.sample_latents``: o itself, or an image model's z), and ``context [Nb, C]``
  float32: the reference's likelihood context (``WorldModel.likelihood_context``; C = 0 for a
  model without one); both valid where ``observed [Nb]`` bool, set when a simulation first joins
  the branch (a branch never joined needs no observation).
- ``scratch [Nb]`` int64: work space of :meth:`BeliefTree.representatives` (which position stands for a node).
- ``psi [Nb, A]``: preferences Psi(b, a) where the action was expanded at the node's last backup
  (a value of the PORPP update), ``UNSET_PSI`` where the action has never been updated; such an
  action enters its first update from the reference preference, whatever its order (a marker
  value instead of a 0/1 table: one table fewer to gather and write on every level).
- ``num_expanded [Nb]`` int16: how many of the node's actions have a visit (counted by the planner
  as it expands them: the backup asks whether all have been tried, and a plan reports how many
  action nodes it made, without a pass over ``action_visits``).
- ``action_order [Nb]`` int32: which random permutation of the actions the node opens them in
  under action progressive widening: a row of ``action_orders [P, A]`` int16 (the rank of each
  action; ``P`` = ``ORDER_POOL`` uniformly random permutations made with the tree, each node drawing
  one uniformly: sorting fresh keys for every new node took a sixth of the search time, and
  writing the drawn row into a per-node ``[Nb, A]`` table a thirtieth). :meth:`BeliefTree.action_ranks`
  reads the ranks of given nodes.

Action nodes (columns):

- ``action_visits [Nb, A]`` float64: N(a), terminated simulations included.
- ``action_return [Nb, A]`` float64: C(a) + gamma sum_o N(o) V(o): the immediate rewards, plus the
  discounted children's values kept up to date incrementally by the backup (float64, so that the
  running sums do not drift).
- ``num_children [Nb, A]`` int64: |C(a)|; ``child_start [Nb, A]``, ``child_capacity [Nb, A]`` int64:
  the block of ``child_pool`` listing the children (sizes are powers of two; a full block moves to
  one twice as large, so every insertion is amortised O(1)).

``child_pool [P]`` int64: belief-node ids, the children of each action node contiguous in its block.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from voila.ops import select

SINK = 0  # row of the sink belief node (its action nodes are flat ids 0 .. A - 1)
ROOT = 1  # row of the root belief node
LEAF_ESTIMATES = ("min", "mean", "mean_minus_sd")  # how a node combines its arrivals' leaf values into H(b)
CLEARED = (  # the tables an empty node holds zeros in (leaf_total: +inf or 0 by the leaf estimate; psi: UNSET_PSI)
    "visits", "leaf_square", "weighted_value", "observed", "num_expanded",
    "action_visits", "action_return", "num_children", "child_start", "child_capacity",
)
UNSET_PSI = 1e30  # psi of an action never updated at its node: far above any preference (inf in float16)
ORDER_POOL = 1 << 12  # random action orders drawn once per tree, one per new node (73 KB for 9 actions: a pool of 65,536 missed the cache, 3x slower to read)
CLEAR_CHUNK = 1 << 15  # rows cleared at a time, ahead of the rows handed out


class BeliefTree:
    """Tensor tables of a belief tree (see the module docstring for every table and shape)."""

    def __init__(
        self,
        num_actions: int,
        state_dim: int,
        latent_shape: Sequence[int],
        obs_dtype: torch.dtype,
        dtype: torch.dtype,
        device: torch.device,
        capacity: int = 1 << 14,
        generator: torch.Generator | None = None,
        leaf_estimate: str = "min",
        context_dim: int = 0,
    ):
        if num_actions > torch.iinfo(torch.int16).max:
            raise ValueError(f"the belief tree supports at most 32767 actions, got {num_actions}")
        if leaf_estimate not in LEAF_ESTIMATES:
            raise ValueError(f"leaf_estimate must be one of {LEAF_ESTIMATES}, got {leaf_estimate!r}")
        self.num_actions, self.device, self.dtype, self.leaf_mode = num_actions, device, dtype, leaf_estimate
        f64, i64, a = torch.float64, torch.long, (num_actions,)
        specs = {
            "visits": ((), f64),
            "leaf_total": ((), f64),
            "leaf_square": ((), f64),
            "weighted_value": ((), f64),
            "parent": ((), i64),
            "obs": (tuple(latent_shape), obs_dtype),
            "state": ((state_dim,), dtype),
            "context": ((context_dim,), torch.float32),
            "observed": ((), torch.bool),
            "scratch": ((), i64),
            "psi": (a, dtype),
            "action_order": ((), torch.int32),
            "num_expanded": ((), torch.int16),
            "action_visits": (a, f64),
            "action_return": (a, f64),
            "num_children": (a, i64),
            "child_start": (a, i64),
            "child_capacity": (a, i64),
        }
        self.tables = {k: torch.empty((capacity, *s), dtype=t, device=device) for k, (s, t) in specs.items()}
        self.num_nodes = 0
        self._clean_end = 0  # rows num_nodes .. _clean_end are empty; rows from _clean_end on are not cleared yet
        self.child_pool = torch.empty(4 * capacity, dtype=i64, device=device)
        pool = min(ORDER_POOL, max(1024, (1 << 22) // num_actions))  # at most ~4M entries
        keys = torch.rand(pool, num_actions, generator=generator, device=device)
        self.action_orders = keys.argsort(dim=1).argsort(dim=1).to(torch.int16)  # [pool, A]
        self._empty(generator)

    def __getitem__(self, name: str) -> torch.Tensor:
        return self.tables[name]

    def flat(self, name: str) -> torch.Tensor:
        """An action-node table ``[Nb, A]`` viewed as ``[Nb * A]``, indexed by flat ids."""
        return self.tables[name].view(-1)

    @property
    def capacity(self) -> int:
        return self.tables["visits"].shape[0]

    def reset(self, generator: torch.Generator | None = None) -> None:
        """Empty the tree (keeping its buffers): only the sink and a fresh root remain.

        The rows the last tree used are cleared here, one pass per table; rows are otherwise cleared
        in chunks of ``CLEAR_CHUNK`` just ahead of the rows :meth:`new_nodes` hands out, so that rows
        are never cleared before they are needed (a table's memory is first touched then: clearing a
        whole doubled table at once stalled a plan by up to 0.65 s). Where the last tree filled more
        than half of the tables (or of the child pool), they are doubled here, empty, rather than
        grown by copying in the middle of the next plan's descent."""
        if self.num_nodes > self.capacity // 2:
            self.tables = {k: torch.empty((2 * t.shape[0], *t.shape[1:]), dtype=t.dtype, device=t.device)
                           for k, t in self.tables.items()}
            self.num_nodes = self._clean_end = 0  # fresh tables: cleared as their rows are handed out
        if self.pool_used > self.child_pool.numel() // 2:
            self.child_pool = torch.empty(2 * self.child_pool.numel(), dtype=torch.long, device=self.device)
        self._empty(generator)

    def _empty(self, generator: torch.Generator | None) -> None:
        """Clear the rows in use and start the sink and a fresh root."""
        self._clear(slice(0, self.num_nodes))
        self._clean_end = max(self._clean_end, self.num_nodes)
        self.num_nodes = 0
        self.pool_used = 0
        self.new_nodes(2, parent=torch.zeros(2, dtype=torch.long, device=self.device), generator=generator)

    def _clear(self, rows: slice) -> None:
        """Empty belief nodes in ``rows``: counts, sums and child blocks 0, preferences
        ``UNSET_PSI``, the leaf total +inf (``leaf_estimate="min"``) or 0."""
        for name in CLEARED:
            self.tables[name][rows].zero_()
        self.tables["psi"][rows].fill_(UNSET_PSI)
        self.tables["leaf_total"][rows].fill_(torch.inf if self.leaf_mode == "min" else 0.0)

    def reserve(self, rows: int) -> None:
        """Make room for ``rows`` more belief nodes, empty: the tables doubled as needed (the rows
        in use copied over) and the rows to be handed out cleared (with a chunk beyond)."""
        needed, capacity = self.num_nodes + rows, self.capacity
        if needed > capacity:
            while capacity < needed:
                capacity *= 2
            for name, old in self.tables.items():
                new = torch.empty((capacity, *old.shape[1:]), dtype=old.dtype, device=old.device)
                new[: self.num_nodes].copy_(old[: self.num_nodes])
                self.tables[name] = new
            self._clean_end = self.num_nodes
        if needed > self._clean_end:
            end = min(capacity, max(needed, self._clean_end + CLEAR_CHUNK))
            self._clear(slice(self._clean_end, end))
            self._clean_end = end

    def new_nodes(
        self,
        n: int,
        parent: torch.Tensor,
        state: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> slice:
        """Append ``n`` empty belief nodes under action nodes ``parent [n]`` (flat ids); returns
        their rows. ``state [n, S]``: the successor states that open the branches (unset for the
        sink and the root); their observations are drawn later (``observed`` 0). The rows are empty
        (:meth:`reset`, :meth:`reserve`): a new node's preferences are all ``UNSET_PSI``.
        """
        self.reserve(n)
        rows = slice(self.num_nodes, self.num_nodes + n)
        t = self.tables
        t["parent"][rows] = parent
        t["action_order"][rows] = torch.randint(self.action_orders.shape[0], (n,), generator=generator, device=self.device)
        if state is not None:
            t["state"][rows] = state
        self.num_nodes += n
        return rows

    def action_ranks(self, nodes: torch.Tensor) -> torch.Tensor:
        """The rank of every action in the opening order of ``nodes [B]``: ``-> [B, A]`` int16
        (action a opens as the (rank + 1)-th)."""
        return self.action_orders.index_select(0, self.tables["action_order"].index_select(0, nodes))

    def representatives(self, nodes: torch.Tensor) -> torch.Tensor:
        """Which positions of ``nodes [M]`` (belief-node ids, with repeats) stand for their node,
        one per distinct node: the position that wins a scatter to the node's ``scratch`` cell (no
        sort needed): ``-> [M]`` bool."""
        position = torch.arange(nodes.shape[0], device=nodes.device)
        scratch = self.tables["scratch"]
        scratch.index_copy_(0, nodes, position)
        return scratch.index_select(0, nodes) == position

    def move_child_blocks(self, actions: torch.Tensor, needed: torch.Tensor) -> None:
        """Give action nodes ``actions [G]`` (distinct flat ids) blocks of at least ``needed [G]``
        child slots: fresh blocks at the end of the pool, sized the power of two >= max(needed, 4),
        with the current children copied over. ``G`` may be 0.
        """
        if actions.numel() == 0:
            return
        capacity = torch.exp2(torch.ceil(torch.log2(needed.clamp(min=4).double()))).long()
        capacity = torch.where(capacity < needed, capacity * 2, capacity)  # guard against rounding
        offsets = torch.cumsum(capacity, 0)
        total = int(offsets[-1])
        if self.pool_used + total > self.child_pool.numel():
            size = self.child_pool.numel()
            while size < self.pool_used + total:
                size *= 2
            pool = torch.empty(size, dtype=torch.long, device=self.device)
            pool[: self.pool_used].copy_(self.child_pool[: self.pool_used])
            self.child_pool = pool
        starts = self.pool_used + offsets - capacity
        count = self.flat("num_children").index_select(0, actions)
        moved = int(count.sum())
        if moved:
            owner = torch.repeat_interleave(torch.arange(actions.numel(), device=self.device), count, output_size=moved)
            within = torch.arange(moved, device=self.device) - (torch.cumsum(count, 0) - count)[owner]
            old_start = self.flat("child_start").index_select(0, actions)
            self.child_pool[starts[owner] + within] = self.child_pool[old_start[owner] + within]
        self.flat("child_start").index_copy_(0, actions, starts)
        self.flat("child_capacity").index_copy_(0, actions, capacity)
        self.pool_used += total

    def add_arrivals(self, nodes: torch.Tensor, leaf_values: torch.Tensor, arrived: torch.Tensor) -> None:
        """Count the states arriving at ``nodes [B]`` where ``arrived [B]`` (bool) and fold their
        ``leaf_values [B]`` (float64) into ``leaf_total`` (and ``leaf_square``)."""
        self.tables["visits"].index_add_(0, nodes, arrived.double())
        if self.leaf_mode == "min":
            self.tables["leaf_total"].scatter_reduce_(0, nodes, torch.where(arrived, leaf_values, torch.inf), "amin")
            return
        values = select(arrived, leaf_values, torch.zeros_like(leaf_values))
        self.tables["leaf_total"].index_add_(0, nodes, values)
        if self.leaf_mode == "mean_minus_sd":
            self.tables["leaf_square"].index_add_(0, nodes, values * values)

    def leaf_estimate(self, nodes: torch.Tensor) -> torch.Tensor:
        """H(b) of ``nodes [B]`` (0 before the first arrival): ``-> [B]`` float64. The minimum of
        the arrivals' leaf values falls as arrivals accumulate (in expectation, without bound);
        the mean and the mean minus one sample standard deviation do not depend on the number
        of arrivals in expectation (the latter from two arrivals on, up to the small bias of the
        sample standard deviation)."""
        total = self.tables["leaf_total"].index_select(0, nodes)
        if self.leaf_mode == "min":
            return torch.nan_to_num(total, posinf=0.0)  # (a where on total == inf is 20x slower on CPU)
        count = self.tables["visits"].index_select(0, nodes)
        mean = total / count.clamp(min=1)
        if self.leaf_mode == "mean":
            return mean
        square = self.tables["leaf_square"].index_select(0, nodes)
        variance = (square - count * mean * mean).clamp_(min=0) / (count - 1).clamp(min=1)
        return mean - variance.sqrt()
