"""VOPP: known optimal actions on Tiger, exact values on an enumerable problem, what looking is
worth under each leaf estimate, input errors, widening bounds, the planner benchmark."""

from __future__ import annotations

import itertools
import json
import math
import time

import pytest
import torch

import voila
from voila.belief import ParticleBelief
from voila.pomdp import Task, WorldModel

# --- Tiger, ending when a door is opened ------------------------------------------------------
LISTEN, OPEN_LEFT, OPEN_RIGHT = 0, 1, 2
HEAR_CORRECT = 0.85


class TigerWorld(WorldModel):
    """State (tiger_right in {0, 1}, done in {0, 1}); listening hears the tiger's side with 0.85."""

    state_dim = 2
    obs_shape = (1,)
    num_actions = 3

    def sample_next_states(self, states, actions, generator=None):
        done = torch.where(actions == LISTEN, states[:, 1], torch.ones_like(states[:, 1]))
        return torch.stack([states[:, 0], done], dim=1)

    def sample_observations(self, next_states, actions, generator=None):
        u = torch.rand(next_states.shape[0], generator=generator, dtype=next_states.dtype)
        correct = next_states[:, 0]
        heard = torch.where(u < HEAR_CORRECT, correct, 1 - correct)
        return torch.where(actions == LISTEN, heard, (u < 0.5).to(heard.dtype))[:, None]

    def log_likelihood(self, next_states, actions, observations):
        match = observations[:, 0] == next_states[:, 0]
        listen = torch.where(match, math.log(HEAR_CORRECT), math.log(1 - HEAR_CORRECT))
        return torch.where(actions == LISTEN, listen, math.log(0.5)).to(next_states.dtype)


class TigerTask(Task):
    discount = 0.95
    max_steps = 50
    num_actions = 3

    def sample_initial_states(self, n, generator=None, device=None):
        right = (torch.rand(n, generator=generator) < 0.5).float()
        return torch.stack([right, torch.zeros(n)], dim=1)

    def reward(self, states, actions, next_states):
        right = states[:, 0] == 1
        opened_tiger = ((actions == OPEN_LEFT) & ~right) | ((actions == OPEN_RIGHT) & right)
        opened = actions != LISTEN
        return torch.where(opened, torch.where(opened_tiger, -100.0, 10.0), -1.0)

    def is_terminal(self, next_states):
        return next_states[:, 1] == 1


def tiger_belief(p_left: float) -> ParticleBelief:
    """Two particles: tiger left (weight p_left) and tiger right."""
    particles = torch.tensor([[0.0, 0.0], [1.0, 0.0]])
    return ParticleBelief(particles, torch.tensor([p_left, 1 - p_left]).log())


@pytest.mark.parametrize(
    ("p_left", "optimal"),
    # Value iteration on the belief simplex (gamma 0.95): at 0.5 listening is worth 3.8 against
    # -45 for either door; at 0.95 listening (6.8) still beats opening the right door (4.5); at
    # 0.995 opening the right door (9.45) beats listening (8.0). (At 0.97, 7.2 against 6.7, this
    # budget's estimate of listening, about +-0.3, opens the door for a third of the seeds.)
    [(0.5, LISTEN), (0.95, LISTEN), (0.995, OPEN_RIGHT), (0.005, OPEN_LEFT)],
)
def test_tiger_root_action_is_optimal(p_left, optimal):
    config = voila.VOPPConfig(
        num_parallel_sims=4096, max_depth=12, depth_beta=4, eta=2.0, alpha_o=0.5, simulations=4096 * 60, seed=1
    )
    planner = voila.VOPP(TigerTask(), TigerWorld(), config)
    action, info = planner.plan(tiger_belief(p_left), time_budget_s=60.0)
    assert action == optimal, info["root_psi"]
    assert isinstance(action, int)


# --- an enumerable chain: exact belief-space value by brute force -------------------------------
CHAIN_LENGTH, SUCCESS = 4, 0.7  # cells 0..4, the goal is cell 4; a move succeeds with 0.7


class ChainWorld(WorldModel):
    """x in {0..4}; actions left / stay / right; a move succeeds with 0.7, else x stays.

    The observation is constant, so the belief after an action sequence is the exact predictive
    distribution and the problem's value is a finite expectimax over action sequences."""

    state_dim = 1
    obs_shape = (1,)
    num_actions = 3

    def sample_next_states(self, states, actions, generator=None):
        ok = torch.rand(states.shape[0], generator=generator, dtype=states.dtype) < SUCCESS
        moved = (states[:, 0] + (actions - 1).to(states.dtype)).clamp(0, CHAIN_LENGTH)
        return torch.where(ok, moved, states[:, 0])[:, None]

    def sample_observations(self, next_states, actions, generator=None):
        return torch.zeros_like(next_states)

    def log_likelihood(self, next_states, actions, observations):
        return torch.zeros(next_states.shape[0], dtype=next_states.dtype)


class ChainTask(Task):
    discount = 0.9
    max_steps = 20
    num_actions = 3

    def sample_initial_states(self, n, generator=None, device=None):
        return torch.ones(n, 1)

    def reward(self, states, actions, next_states):
        return torch.where(self.is_terminal(next_states), 10.0, -1.0)

    def is_terminal(self, next_states):
        return next_states[:, 0] == CHAIN_LENGTH

    def heuristic_value(self, states):
        return 2.0 * states[:, 0]


def chain_value(belief: dict[int, float], depth: int, task: ChainTask, leaf: str = "mean") -> float:
    """max over actions of the exact expected return, depth levels, and at the leaves the mean
    (``leaf="mean"``) or the minimum over the support (``"min"``) of the heuristic."""
    if depth == 0:
        if leaf == "min":
            return min(2.0 * x for x, p in belief.items() if p > 0)
        return sum(p * 2.0 * x for x, p in belief.items())
    best = -math.inf
    for action in range(3):
        reward, going_on = 0.0, {}
        for x, p in belief.items():
            moved = min(max(x + action - 1, 0), CHAIN_LENGTH)
            for nx, q in ((moved, SUCCESS), (x, 1 - SUCCESS)) if moved != x else ((x, 1.0),):
                if nx == CHAIN_LENGTH:
                    reward += p * q * 10.0
                else:
                    reward += p * q * -1.0
                    going_on[nx] = going_on.get(nx, 0.0) + p * q
        mass = sum(going_on.values())
        rest = chain_value({x: p / mass for x, p in going_on.items()}, depth - 1, task, leaf) if mass > 0 else 0.0
        best = max(best, reward + task.discount * mass * rest)
    return best


@pytest.mark.parametrize(("start", "leaf"), [(1.0, "mean"), (2.0, "mean"), (1.0, "min"), (2.0, "min")])
def test_backup_matches_brute_force_value(start, leaf):
    depth = 3
    task = ChainTask()
    exact = chain_value({int(start): 1.0}, depth, task, leaf)
    config = voila.VOPPConfig(
        num_parallel_sims=8192, max_depth=depth, depth_beta=depth, eta=2.0, alpha_o=0.25, simulations=8192 * 60,
        seed=2, leaf_estimate=leaf,
    )
    planner = voila.VOPP(task, ChainWorld(), config)
    belief = ParticleBelief(torch.full((8, 1), start))
    action, info = planner.plan(belief, time_budget_s=60.0)
    assert info["max_depth"] == depth
    # The minimum over the arrivals lies above the minimum over the support (some arrivals are
    # copies: a branch's resampling keeps its reference state with probability ~1/K here).
    tolerance = 0.07 if leaf == "min" else 0.05
    assert planner.root_value() == pytest.approx(exact, abs=tolerance)
    # The root's best preference also tracks the value: Psi(root, a*) -> V(root).
    assert max(p for p in info["root_psi"] if not math.isnan(p)) == pytest.approx(exact, abs=tolerance)
    assert action == 2  # moving right is the only way to the goal


def test_expanded_action_counts_match_the_visit_table():
    """The per-node count of expanded actions (kept as the descent expands them, read by the
    backup's "every action tried" test) and the plan's action-node count equal a count over
    the visit table, on a problem where simulations end in the middle of a level."""
    config = voila.VOPPConfig(num_parallel_sims=512, max_depth=4, depth_beta=4, simulations=512 * 6, seed=3)
    planner = voila.VOPP(ChainTask(), ChainWorld(), config)
    _, info = planner.plan(ParticleBelief(torch.full((8, 1), 2.0)), time_budget_s=60.0)
    tree = planner.tree
    expanded = tree["action_visits"][: tree.num_nodes] > 0
    assert torch.equal(tree["num_expanded"][: tree.num_nodes].long(), expanded.sum(dim=1))
    assert info["action_nodes"] == int(expanded[1:].sum()) > 0
    assert bool((tree["num_expanded"][2 : tree.num_nodes] < 3).any())  # some node has untried actions


def test_brute_force_reference_is_sane():
    # One step from x = 3: right reaches the goal with 0.7 (10) or stays (-1 + 0.9 * h(3) = 4.4).
    task = ChainTask()
    assert chain_value({3: 1.0}, 1, task) == pytest.approx(0.7 * 10 + 0.3 * (-1 + 0.9 * 6.0))
    assert all(chain_value({x: 1.0}, d, task) > -10 for x, d in itertools.product(range(4), range(4)))
    # The minimum leaf: from x = 1, one step right leaves {2: 0.7, 1: 0.3}, worst leaf 2 * 1.
    assert chain_value({1: 1.0}, 1, task, "min") == pytest.approx(-1 + 0.9 * 2.0)
    assert chain_value({1: 1.0}, 1, task, "mean") == pytest.approx(-1 + 0.9 * (0.7 * 4.0 + 0.3 * 2.0))


# --- partly expanded nodes: every action enters the update from the same reference -------------
class EndlessChainTask(Task):
    """ChainWorld's cells with no end: gamma 1, the reward is the cell reached, the heuristic
    2 x + ``offset``. Every simulation runs to the leaves, so a constant offset of the heuristic
    shifts every value of the tree by the same constant and must change no decision."""

    discount = 1.0
    max_steps = 20
    num_actions = 3

    def __init__(self, offset: float = 0.0):
        self.offset = offset

    def sample_initial_states(self, n, generator=None, device=None):
        return torch.ones(n, 1)

    def reward(self, states, actions, next_states):
        return next_states[:, 0]

    def is_terminal(self, next_states):
        return torch.zeros(next_states.shape[0], dtype=torch.bool)

    def heuristic_value(self, states):
        return 2.0 * states[:, 0] + self.offset


def small_batch_plan(task, seed, sims=32, iterations=150, depth=3):
    """A plan of ``iterations`` small batches (most nodes partly expanded at their first backups)."""
    config = voila.VOPPConfig(num_parallel_sims=sims, max_depth=depth, depth_beta=depth, simulations=sims * iterations,
                              seed=seed, leaf_estimate="mean", dtype=torch.float64)
    planner = voila.VOPP(task, ChainWorld(), config)
    action, info = planner.plan(ParticleBelief(torch.ones(8, 1, dtype=torch.float64)), 60.0)
    return planner, action, info


@pytest.mark.parametrize("offset", [50.0, 200.0])
def test_a_constant_heuristic_offset_changes_no_decision(offset):
    for seed in range(3):
        base_planner, base_action, _ = small_batch_plan(EndlessChainTask(0.0), seed)
        planner, action, _ = small_batch_plan(EndlessChainTask(offset), seed)
        assert action == base_action == 2  # moving right is best
        # The same tree, every value shifted by the offset.
        tree, base_tree = planner.tree, base_planner.tree
        assert tree["action_visits"][1].tolist() == base_tree["action_visits"][1].tolist()
        assert planner.root_value() - base_planner.root_value() == pytest.approx(offset, abs=1e-6)
        q = tree["action_return"][1] / tree["action_visits"][1]
        base_q = base_tree["action_return"][1] / base_tree["action_visits"][1]
        assert (q - offset).tolist() == pytest.approx(base_q.tolist(), abs=1e-6)
        expanded = planner.tree["action_visits"][1 : planner.tree.num_nodes] > 0
        assert bool((~expanded).any())  # some nodes were partly expanded


def endless_chain_value(belief: dict[int, float], depth: int, offset: float) -> float:
    """max over actions of EndlessChainTask's exact expected return over ``depth`` levels, the
    heuristic's mean at the leaves."""
    if depth == 0:
        return sum(p * (2.0 * x + offset) for x, p in belief.items())
    best = -math.inf
    for action in range(3):
        reached = {}
        for x, p in belief.items():
            moved = min(max(x + action - 1, 0), CHAIN_LENGTH)
            for nx, q in ((moved, SUCCESS), (x, 1 - SUCCESS)) if moved != x else ((x, 1.0),):
                reached[nx] = reached.get(nx, 0.0) + p * q
        reward = sum(p * x for x, p in reached.items())
        best = max(best, reward + endless_chain_value(reached, depth - 1, offset))
    return best


@pytest.mark.parametrize("offset", [0.0, 100.0])
def test_partly_expanded_nodes_back_up_the_brute_force_value(offset):
    exact = endless_chain_value({1: 1.0}, 3, offset)
    planner, action, info = small_batch_plan(EndlessChainTask(offset), seed=1, sims=1024, iterations=50)
    assert planner.root_value() == pytest.approx(exact, abs=0.1)
    assert action == 2


# --- Look or guess: the goal's side is hidden, looking reveals it ------------------------------
LOOK, GO_LEFT, GO_RIGHT = 0, 1, 2
CORRIDOR_END = 3


class LookWorld(WorldModel):
    """State (side in {-1, 1}, x in {-3..3}); LOOK observes the side, moves observe 0."""

    state_dim = 2
    obs_shape = (1,)
    num_actions = 3

    def sample_next_states(self, states, actions, generator=None):
        step = torch.where(actions == GO_LEFT, -1.0, torch.where(actions == GO_RIGHT, 1.0, 0.0))
        return torch.stack([states[:, 0], (states[:, 1] + step).clamp(-CORRIDOR_END, CORRIDOR_END)], dim=1)

    def sample_observations(self, next_states, actions, generator=None):
        return torch.where(actions == LOOK, next_states[:, 0], 0.0)[:, None]

    def log_likelihood(self, next_states, actions, observations):
        expected = torch.where(actions == LOOK, next_states[:, 0], 0.0)
        return torch.where(observations[:, 0] == expected, 0.0, -30.0)


class LookTask(Task):
    """-1 a step; the end x = 3 side is the goal (+10), the other end a trap (-10); both terminal."""

    discount = 0.95
    max_steps = 20
    num_actions = 3

    def sample_initial_states(self, n, generator=None, device=None):
        side = torch.where(torch.rand(n, generator=generator) < 0.5, -1.0, 1.0)
        return torch.stack([side, torch.zeros(n)], dim=1)

    def reward(self, states, actions, next_states):
        at_end = next_states[:, 1].abs() == CORRIDOR_END
        right_end = next_states[:, 1] == CORRIDOR_END * next_states[:, 0]
        return torch.where(at_end, torch.where(right_end, 10.0, -10.0), -1.0)

    def is_terminal(self, next_states):
        return next_states[:, 1].abs() == CORRIDOR_END

    def heuristic_value(self, states):
        """Walking straight to the goal with the side known: n - 1 steps of -1, then +10."""
        n = (CORRIDOR_END * states[:, 0] - states[:, 1]).abs()
        value = -(1 - self.discount ** (n - 1)) / (1 - self.discount) + self.discount ** (n - 1) * 10.0
        return torch.where(self.is_terminal(states), 0.0, value)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_minimum_leaf_estimate_makes_looking_pay(seed):
    # From x = 0 with the side 50/50, looking first is optimal (guessing walks into the trap half
    # the time). One level deep, the heuristic's mean over the mixed belief after a move (7.101)
    # is no worse than its value after looking (7.075): the mean leaf estimate sees no use in
    # looking. The minimum values the belief after a move at its worse side (5.702).
    def root_q(leaf):
        config = voila.VOPPConfig(num_parallel_sims=2048, max_depth=1, depth_beta=1, simulations=2048 * 40,
                                  seed=seed, leaf_estimate=leaf)
        planner = voila.VOPP(LookTask(), LookWorld(), config)
        sides = torch.tensor([-1.0, 1.0]).repeat(32)
        action, _ = planner.plan(ParticleBelief(torch.stack([sides, torch.zeros(64)], dim=1)), 60.0)
        tree = planner.tree
        return action, (tree["action_return"][1] / tree["action_visits"][1]).tolist()

    action, q = root_q("min")
    assert action == LOOK
    assert q[LOOK] - max(q[GO_LEFT], q[GO_RIGHT]) == pytest.approx(0.95 * (7.075 - 5.702), abs=0.1)
    _, q = root_q("mean")
    assert max(q[GO_LEFT], q[GO_RIGHT]) - q[LOOK] == pytest.approx(0.95 * (7.101 - 7.075), abs=0.1)


# --- input errors ---------------------------------------------------------------------------------
def test_bad_inputs_raise_clear_errors():
    problem = voila.make("floor-positioning")
    planner = voila.VOPP(problem.task, problem.true_model, voila.VOPPConfig(num_parallel_sims=64))
    belief = problem.initial_belief(16)
    with pytest.raises(ValueError, match="state_dim"):
        planner.plan(ParticleBelief(torch.zeros(4, 3)), 0.1)
    with pytest.raises(ValueError, match="time_budget_s"):
        planner.plan(belief, 0.0)
    with pytest.raises(ValueError, match="eta"):
        voila.VOPPConfig(eta=0.0)
    with pytest.raises(ValueError, match="num_candidates"):
        voila.VOPPConfig(num_candidates=1)
    with pytest.raises(ValueError, match="leaf_estimate"):
        voila.VOPPConfig(leaf_estimate="max")
    with pytest.raises(ValueError, match="float32's range.*float16"):
        voila.VOPPConfig(dtype=torch.float16)
    # bfloat16 has float32's range: the marker of untried actions fits, and a plan runs.
    bf16 = voila.VOPP(problem.task, problem.true_model, voila.VOPPConfig(dtype=torch.bfloat16, num_parallel_sims=64, simulations=128))
    assert 0 <= bf16.plan(belief, 5.0)[0] < 9


def test_floor_positioning_plan_reports_search_numbers():
    problem = voila.make("floor-positioning")
    config = voila.VOPPConfig(num_parallel_sims=512, max_depth=8, simulations=512 * 4)
    planner = voila.VOPP(problem.task, problem.true_model, config)
    action, info = planner.plan(problem.initial_belief(200, generator=torch.Generator().manual_seed(0)), 30.0)
    assert 0 <= action < 9 and isinstance(action, int)
    assert info["simulations"] == 512 * 4 and info["iterations"] == 4
    assert info["sim_steps"] > info["simulations"] and 1 <= info["max_depth"] <= 8
    assert info["tree_nodes"] > 1 and info["time_s"] > 0
    # A second plan reuses the tree's buffers and gives a fresh tree.
    _, again = planner.plan(problem.initial_belief(200), 30.0)
    assert again["simulations"] == 512 * 4


@pytest.mark.parametrize("leaf_estimate", ["min", "mean"])
def test_the_tree_hands_out_empty_rows(leaf_estimate, monkeypatch):
    """Rows are cleared just before they are handed out (never all at once): whatever the rows
    held before (a used tree, memory never cleared), every row :meth:`new_nodes` hands out is
    empty, through growth in the descent, a reset and a doubling at the reset."""
    from voila.planning import tree as tree_module
    from voila.planning.tree import CLEARED, BeliefTree

    monkeypatch.setattr(tree_module, "CLEAR_CHUNK", 16)
    empty_leaf = torch.inf if leaf_estimate == "min" else 0.0
    tree = BeliefTree(9, 2, (4,), torch.float32, torch.float32, torch.device("cpu"), capacity=64,
                      leaf_estimate=leaf_estimate)
    for table in tree.tables.values():  # rows not cleared yet hold garbage
        table[tree._clean_end :] = 7

    def hand_out_and_check(n):
        rows = tree.new_nodes(n, parent=torch.zeros(n, dtype=torch.long))
        for name in CLEARED:
            assert not tree[name][rows].any(), name
        assert (tree["leaf_total"][rows] == empty_leaf).all()
        for name in CLEARED:  # the rows are then used
            tree[name][rows] = 3
        tree["leaf_total"][rows] = 3

    for n in (5, 30, 100):  # within the first chunk, past it, past the capacity (the tables double)
        hand_out_and_check(n)
    assert tree.capacity == 256 and tree.num_nodes == 137
    tree.reset()  # more than half full: doubled, empty
    assert tree.capacity == 512 and tree.num_nodes == 2
    for table in tree.tables.values():
        table[tree._clean_end :] = 7
    for n in (40, 60):
        hand_out_and_check(n)
    tree.reset()  # less than half full: the same tables, the used rows cleared
    assert tree.capacity == 512 and tree.num_nodes == 2
    for n in (90, 200):
        hand_out_and_check(n)


def floor_positioning_tree(config: voila.VOPPConfig, seed: int):
    """The tree of one FloorPositioning plan from 500 particles of the initial belief."""
    problem = voila.make("floor-positioning")
    planner = voila.VOPP(problem.task, problem.true_model, config)
    planner.plan(problem.initial_belief(500, generator=torch.Generator().manual_seed(seed)), 30.0)
    return planner.tree


def test_progressive_widening_bounds_and_tree_links():
    config = voila.VOPPConfig(num_parallel_sims=1024, max_depth=6, k_o=1.0, alpha_o=0.5, simulations=1024 * 5)
    tree = floor_positioning_tree(config, seed=3)
    rows = slice(1, tree.num_nodes)  # every node but the sink
    visits = tree["action_visits"][rows].flatten()
    children = tree["num_children"][rows].flatten()
    assert bool((children <= torch.ceil(config.k_o * visits**config.alpha_o)).all())
    assert int(children.sum()) == tree.num_nodes - 2  # every node but the sink and the root is a child
    # Each listed child points back to its action node, and no child is listed twice.
    flat = torch.arange(tree.num_nodes * 9).view(-1, 9)[rows].flatten()
    owner = torch.repeat_interleave(flat, children)
    first = torch.repeat_interleave(tree["child_start"][rows].flatten(), children)
    within = torch.arange(owner.numel()) - torch.repeat_interleave(torch.cumsum(children, 0) - children, children)
    kids = tree.child_pool[first + within]
    assert bool((tree["parent"][kids] == owner).all())
    assert torch.unique(kids).numel() == kids.numel() == tree.num_nodes - 2
    # Visits are conserved: arrivals at a node's children never exceed its action's visits.
    arrivals = torch.zeros(tree.num_nodes * 9, dtype=torch.float64)
    arrivals.index_add_(0, tree["parent"][2 : tree.num_nodes], tree["visits"][2 : tree.num_nodes])
    assert bool((arrivals.view(-1, 9)[rows].flatten() <= visits).all())


# --- action progressive widening ------------------------------------------------------------------
def test_action_widening_bounds_the_expanded_actions():
    config = voila.VOPPConfig(num_parallel_sims=1024, max_depth=6, k_a=1.0, alpha_a=0.5, simulations=1024 * 5)
    tree = floor_positioning_tree(config, seed=5)
    rows = slice(1, tree.num_nodes)
    expanded = tree["action_visits"][rows] > 0
    opened = torch.ceil(config.k_a * tree["visits"][rows] ** config.alpha_a).clamp(min=1)
    assert bool((expanded.sum(dim=1) <= opened).all())
    # The actions a node opens are the first ones of its own random order.
    assert bool((tree.action_ranks(torch.arange(1, tree.num_nodes))[expanded] < opened[:, None].expand_as(expanded)[expanded]).all())
    # Some node is deep and sparse enough to have opened fewer than all 9 actions.
    assert bool((expanded.sum(dim=1) < 9).any())


# --- the planner benchmark ------------------------------------------------------------------------
def test_bench_planner_writes_rates_and_a_profile(tmp_path, capsys):
    from voila.cli import main

    out = tmp_path / "bench.json"
    args = ["bench", "planner", "--budget", "0.2", "--runs", "2", "--tuned", "256", "--threads", "1",
            "--no-reference", "--profile", "--json", str(out)]
    assert main(args) in (0, None)
    result = json.loads(out.read_text())
    default, fixed, tuned = result["configurations"]
    assert default["name"] == "default" and default["num_parallel_sims"] == voila.VOPPConfig.num_parallel_sims
    assert fixed["mean_batch"] <= voila.VOPPConfig.num_parallel_sims  # no growth (the deadline may cut the last)
    assert tuned["num_parallel_sims"] == 256 and 1 <= tuned["max_depth_reached"] <= voila.VOPPConfig.max_depth
    assert tuned["mean_batch"] <= 256
    for row in (default, fixed, tuned):
        assert row["sim_steps_per_s"] > row["sims_per_s"] > 0  # several steps per simulation
        assert 0 < row["model_time_share"] < 1
    shares = [row["self_cpu_share"] for row in result["profile"]]
    assert len(shares) == 15 and shares == sorted(shares, reverse=True) and 0 < sum(shares) <= 1 + 1e-9
    assert all(row["calls"] >= 1 for row in result["profile"])


def test_bench_planner_plans_each_problem_as_evaluate_does():
    from voila.commands.bench_planner import evaluated_config

    tf = voila.make("target-finding")
    learned = evaluated_config(tf, "runs/model", seed=3)
    assert (learned.max_depth, learned.min_parallel_sims, learned.lam, learned.seed) == (20, 2048, tf.spec.learned_lam, 3)
    assert evaluated_config(tf, "true").lam == 1.0
    assert evaluated_config(voila.make("floor-positioning"), "true", seed=0) == voila.VOPPConfig(seed=0)


# --- leaf estimates -------------------------------------------------------------------------------
def test_mean_minus_sd_leaf_estimate_does_not_fall_with_arrivals():
    from voila.planning.tree import BeliefTree

    tree = BeliefTree(3, 1, (1,), torch.float32, torch.float32, torch.device("cpu"), leaf_estimate="mean_minus_sd")
    tree.new_nodes(2, parent=torch.zeros(2, dtype=torch.long))  # rows 2 (few arrivals) and 3 (many)
    values = torch.randn(2000, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 3.0 + 10.0
    nodes = torch.cat([torch.full((20,), 2), torch.full((1980,), 3)])
    tree.add_arrivals(nodes, values, torch.ones(2000, dtype=torch.bool))
    estimate = tree.leaf_estimate(torch.tensor([2, 3]))
    for row, chunk in ((0, values[:20]), (1, values[20:])):
        assert float(estimate[row]) == pytest.approx(float(chunk.mean() - chunk.std()), rel=1e-9)
    # Both near 10 - 3, whatever the number of arrivals (the minimum of 1980 draws lies near 10 - 3 * 3.4).
    assert abs(float(estimate[0]) - 7.0) < 2.0 and abs(float(estimate[1]) - 7.0) < 0.3
    tree.add_arrivals(torch.tensor([1]), torch.tensor([5.0], dtype=torch.float64), torch.tensor([True]))
    assert float(tree.leaf_estimate(torch.tensor([1]))[0]) == 5.0  # one arrival: no spread yet


def test_cli_planner_options_reach_the_planner_and_its_log(tmp_path, capsys):
    from voila.cli import main

    path = tmp_path / "opts.json"
    args = ["evaluate", "floor-positioning", "--planner", "vopp", "--episodes", "1", "--planning-time", "0.05",
            "--particles", "100", "--threads", "1", "--json", str(path),
            "--planner-option", "leaf_estimate=mean_minus_sd", "--planner-option", "k_o=2", "--planner-option", "gamma=null"]
    assert main(args) == 0
    options = json.loads(path.read_text())["config"]["planner_options"]
    assert options["leaf_estimate"] == "mean_minus_sd" and options["k_o"] == 2 and options["gamma"] is None
    capsys.readouterr()
    assert main(args[:-6] + ["--planner-option", "bogus=1"]) == 2
    assert "unknown --planner-option 'bogus' of VOPPConfig; known: eta" in capsys.readouterr().err
    assert main(args[:-6] + ["--planner-option", "eta"]) == 2
    assert "takes KEY=VALUE" in capsys.readouterr().err
    assert main(args[:-6] + ["--planner-option", "partial_value=hard"]) == 2
    assert "partial_value must be 'leaf' or 'soft'" in capsys.readouterr().err


def test_the_batch_follows_the_time_left_and_the_models_cost():
    """At a measured cost per simulation and level, a batch is num_parallel_sims, or with
    target_iterations the largest power of two that lets the remaining iterations fit, between
    min_parallel_sims and max_parallel_sims; either way no larger than lets MIN_LEVELS levels
    fit in the time left (at least 64); a fixed simulation budget never adapts (its plans depend
    on the seed alone)."""
    from voila.planning.vopp import MIN_LEVELS

    planner = voila.VOPP(TigerTask(), TigerWorld(), voila.VOPPConfig(num_parallel_sims=2048, target_iterations=None))
    planner._level_cost.first_guess(1, 1e-5)  # 10 us per simulation and level
    far = time.perf_counter() + 1000.0
    assert planner._batch(far, 0, 0) == 2048
    near = time.perf_counter() + 0.02  # 20 ms: 3 levels of 512 (15 ms) fit, of 1024 (31 ms) not
    assert planner._batch(near, 3, 0) == 512 and MIN_LEVELS == 3
    assert planner._batch(time.perf_counter() - 1.0, 3, 0) == 64  # past the deadline: the smallest batch
    targeted = voila.VOPP(TigerTask(), TigerWorld(), voila.VOPPConfig(
        min_parallel_sims=256, max_parallel_sims=4096, target_iterations=10, max_depth=4, depth_beta=4.0))
    targeted._level_cost.first_guess(1, 1e-5)
    # 10 iterations of depth 4 at 10 us: 1 s left affords 2,500 -> 2048; 10 s 25,000 -> capped at 4096;
    # 0.1 s 250 -> raised to min_parallel_sims; 5 ms: 3 levels of 256 (7.7 ms) do not fit -> 128
    assert targeted._batch(time.perf_counter() + 1.0, 0, 0) == 2048
    assert targeted._batch(time.perf_counter() + 10.0, 0, 0) == 4096
    assert targeted._batch(time.perf_counter() + 0.1, 0, 0) == 256
    assert targeted._batch(time.perf_counter() + 0.005, 0, 0) == 128
    # after the target iterations, the next one is sized for the whole time left
    assert targeted._batch(time.perf_counter() + 0.1, 10, 0) == 2048
    # the defaults, 1 s left, 8 iterations of depth 15: 1 us a simulation and level affords 8,333
    # (8192, the cap), 5 us 1,666 (1024), 100 us 83 (raised to 512)
    cheap, middling, costly = (voila.VOPP(TigerTask(), TigerWorld(), voila.VOPPConfig()) for _ in range(3))
    for planner, per_sim in ((cheap, 1e-6), (middling, 5e-6), (costly, 1e-4)):
        planner._level_cost.first_guess(1, per_sim)
    assert cheap._batch(time.perf_counter() + 1.0, 0, 0) == voila.VOPPConfig.max_parallel_sims == 8192
    assert middling._batch(time.perf_counter() + 1.0, 0, 0) == 1024
    assert costly._batch(time.perf_counter() + 1.0, 0, 0) == voila.VOPPConfig.min_parallel_sims == 512
    fixed = voila.VOPP(TigerTask(), TigerWorld(), voila.VOPPConfig(num_parallel_sims=2048, simulations=4096))
    fixed._level_cost.first_guess(1, 1e-5)
    assert fixed._batch(near, 1, 2048) == 2048 and fixed._batch(near, 1, 3000) == 1096  # the rest of the budget


def test_the_level_cost_sizes_batches_at_the_largest_recent_batch():
    """Batches are sized at the cost per simulation of the largest size among the recent levels
    (small batches, dearer per simulation, do not shrink them); a timed size's level time is its
    median (one slow level does not move it); the first guess holds until a level is timed; old
    levels leave the window."""
    from voila.planning.vopp import LevelCost

    def level_s(n):  # a fixed 2 ms and 0.3 us a simulation
        return 2e-3 + n * 0.3e-6

    cost = LevelCost(window=12)
    assert not cost.measured
    cost.first_guess(64, 64 * 20e-6)
    assert cost.measured and cost.seconds(1000) == pytest.approx(0.02)
    for size in (512, 4096, 512, 1024, 4096, 64, 64, 64, 4096):
        cost.observe(size, level_s(size))
    cost.observe(4096, 1.0)  # one stall
    assert cost.seconds(4096) == pytest.approx(level_s(4096)) and cost.seconds(64) == pytest.approx(level_s(64))
    assert cost.seconds(8192) == pytest.approx(2 * level_s(4096))  # past the largest: proportionally
    assert cost.largest_batch(2 * level_s(4096)) == 8192 and cost.largest_batch(level_s(4096) / 5000) == 1
    for _ in range(12):  # the machine slows down 3x and plans smaller batches: the old levels are forgotten
        cost.observe(2048, 3 * level_s(2048))
    assert cost.seconds(4096) == pytest.approx(6 * level_s(2048))


def test_small_batches_at_the_end_of_a_plan_do_not_shrink_the_next():
    """A model whose levels cost mostly a fixed 2 ms (small operations) and 0.3 us a simulation,
    timed at 4096 and then at the small batches that end a plan (64 and 512): the next batch is
    8192 (1 s, 8 iterations of depth 15 afford 8.3 ms a level, 4096 took 3.2 ms), where a cost
    per simulation averaged over those levels would have shrunk it."""
    planner = voila.VOPP(TigerTask(), TigerWorld(), voila.VOPPConfig())
    for size in (4096,) * 14 + (512, 64, 64):
        planner._level_cost.observe(size, 2e-3 + size * 0.3e-6)
    assert planner._batch(time.perf_counter() + 1.0, 0, 0) == 8192
    only_small = voila.VOPP(TigerTask(), TigerWorld(), voila.VOPPConfig())
    # a fresh planner's first level, 2.15 ms for 512: it grows (1024 would take 4.3 ms proportionally)
    only_small._level_cost.observe(512, 2e-3 + 512 * 0.3e-6)
    assert only_small._batch(time.perf_counter() + 1.0, 0, 0) == 1024


def test_an_option_of_the_wrong_kind_is_refused_by_name():
    """A string where a number belongs (as --planner-option passes a word through) names the option."""
    with pytest.raises(TypeError, match="min_parallel_sims must be int, got 'abc'"):
        voila.VOPPConfig(min_parallel_sims="abc")
    with pytest.raises(TypeError, match="eta must be float, got True"):
        voila.VOPPConfig(eta=True)
    with pytest.raises(TypeError, match="simulations must be int or None, got 2.5"):
        voila.VOPPConfig(simulations=2.5)
    assert voila.VOPPConfig(eta=3, gamma=None, device="cpu").eta == 3  # an int where a float belongs


def test_a_batch_floor_above_its_ceiling_is_refused():
    with pytest.raises(ValueError, match="min_parallel_sims <= max_parallel_sims"):
        voila.VOPPConfig(min_parallel_sims=2 * voila.VOPPConfig().max_parallel_sims)
    with pytest.raises(ValueError, match="1 <= min_parallel_sims"):
        voila.VOPPConfig(min_parallel_sims=0)


class SlowTigerWorld(TigerWorld):
    """Tiger at a costly model's price: 150 us a state in every transition call."""

    def sample_next_states(self, states, actions, generator=None):
        time.sleep(150e-6 * states.shape[0])
        return super().sample_next_states(states, actions, generator)


def test_a_cheap_model_plans_in_larger_batches_than_a_costly_one():
    """Under a time budget the batches follow the measured cost: Tiger's model (microseconds a
    state) grows them towards max_parallel_sims, the same model at 150 us a state keeps
    min_parallel_sims (20 iterations of 4 levels of 128 would not fit in 0.5 s, nor do 20 of 64)."""
    config = voila.VOPPConfig(num_parallel_sims=64, min_parallel_sims=64, max_parallel_sims=1024, target_iterations=20, max_depth=4,
                              depth_beta=4.0, seed=0)
    cheap = voila.VOPP(TigerTask(), TigerWorld(), config)
    _, info = cheap.plan(tiger_belief(0.5), 0.5)
    assert info["simulations"] / info["iterations"] > 128
    costly = voila.VOPP(TigerTask(), SlowTigerWorld(), config)
    _, info = costly.plan(tiger_belief(0.5), 0.5)
    assert info["simulations"] <= 64 * info["iterations"] and info["iterations"] >= 2


def test_a_fixed_simulation_budget_runs_exactly_that_many_whatever_the_time():
    """With VOPPConfig.simulations the plan runs exactly that many simulations (the last
    iteration what is left) and ignores the time budget: a 1 ms and a 10 s budget give the same
    tree, so an episode depends on its seed alone."""
    problem = voila.make("floor-positioning")
    belief = problem.initial_belief(1000, generator=torch.Generator().manual_seed(0))
    for simulations in (100, 2048 + 300):
        plans = [voila.VOPP(problem.task, problem.true_model, voila.VOPPConfig(simulations=simulations, seed=1))
                 .plan(belief, budget) for budget in (0.001, 10.0)]
        (a_short, short), (a_long, long) = plans
        assert short["simulations"] == long["simulations"] == simulations
        assert short["iterations"] == (1 if simulations <= 2048 else 2)
        assert a_short == a_long and short["root_visits"] == long["root_visits"]
        assert short["tree_nodes"] == long["tree_nodes"] and long["time_s"] < 10.0
