"""FloorPositioning's exact-DP reference values (voila.experiments.optimum) against breadth-first
search on the scalar simulator written from the spec (tests/references/floor_positioning.py)."""

import json
from collections import deque

import pytest
import torch

import voila
from references.floor_positioning import step
from voila.cli import main
from voila.experiments.optimum import optimum_report, optimum_values

GAMMA = 0.99
STAY, SOUTH, NORTH = 4, 1, 7


def fewest_steps(x, y):
    """Fewest moves to the true goal from a known state (BFS over the reference simulator)."""
    start = (round(x, 9), round(y, 9))
    depth, queue = {start: 0}, deque([start])
    while queue:
        u = queue.popleft()
        for action in range(9):
            nx, ny, _, terminal = step(*u, action)
            if terminal:
                return depth[u] + 1
            v = (round(nx, 9), round(ny, 9))
            if v not in depth:
                depth[v] = depth[u] + 1
                queue.append(v)
    raise AssertionError("goal unreachable")


def value(n):
    """The return of reaching the goal on move n: n - 1 rewards of -1, then +100."""
    return -(1 - GAMMA ** (n - 1)) / (1 - GAMMA) + GAMMA ** (n - 1) * 100


def vertical_reveal_value(x, y_rel, first_moves=0, first_dy=0.0):
    """Floor-averaged return of: ``first_moves`` blind moves of ``first_dy``, then straight up or down
    (whichever is shorter) into a short wall's band, where the floor shows, then the shortest path."""
    y_rel += first_moves * first_dy
    best = None
    for direction in (-0.05, 0.05):
        k = 0
        while 0.1 <= y_rel + k * direction <= 0.4:
            k += 1
        n = [first_moves + k + fewest_steps(x, floor + y_rel + k * direction) for floor in (0.0, 0.5)]
        mean = 0.5 * (value(n[0]) + value(n[1]))
        best = mean if best is None else max(best, mean)
    return best


STATES = [(1.0, 0.25), (0.9, 0.12), (1.15, 0.37), (1.05, 0.71), (0.83, 0.88), (1.19, 0.2)]


@pytest.fixture(scope="module")
def values():
    task = voila.make("floor-positioning").task
    return optimum_values(task, torch.tensor(STATES, dtype=torch.float64))


def test_fully_observed_values_are_the_shortest_paths(values):
    for i, (x, y) in enumerate(STATES):
        y_rel = y - 0.5 * (y > 0.5)
        expected = 0.5 * (value(fewest_steps(x, y_rel)) + value(fewest_steps(x, y_rel + 0.5)))
        assert values["fully_observed"][i].item() == pytest.approx(expected, abs=1e-9)


def test_relaxed_values_bound_a_feasible_policy_and_are_ordered(values):
    for i, (x, y) in enumerate(STATES):
        y_rel = y - 0.5 * (y > 0.5)
        from_start, first = values["observed_from_start"][i].item(), values["first_action"][i]
        reveal = vertical_reveal_value(x, y_rel)
        assert reveal - 1e-9 <= from_start  # the vertical reveal is one policy of the relaxed agent
        assert first[SOUTH].item() >= vertical_reveal_value(x, y_rel, 1, -0.05) - 1e-9
        assert first[NORTH].item() >= vertical_reveal_value(x, y_rel, 1, 0.05) - 1e-9
        assert first.max().item() == pytest.approx(from_start, abs=1e-9)  # the first action is not blind here
        assert values["fully_observed"][i].item() > from_start
        # staying put shows nothing new: one step reward, then the same choice
        assert first[STAY].item() == pytest.approx(-1 + GAMMA * from_start, abs=1e-9)


def test_a_gamble_capped_by_a_wall_is_found(values):
    """From (1.05, 0.71) three SE moves reach the band on the lower floor; on the upper floor the
    third is blocked by the short wall at x = 1.2, which caps the loss of the eastward gamble: a
    step better on average than straight down, and the best the relaxed agent can do."""
    ends = []
    for y in (0.21, 0.71):
        x = 1.05
        for _ in range(3):
            x, y, _, _ = step(x, y, 2)
        ends.append((x, y))
    assert ends[1] == pytest.approx((1.15, 0.61))  # blocked
    expected = 0.5 * sum(value(3 + fewest_steps(*end)) for end in ends)
    assert values["observed_from_start"][3].item() == pytest.approx(expected, abs=1e-9)
    assert expected > vertical_reveal_value(1.05, 0.21) + 0.9


def test_report_takes_one_blind_action_for_all_states():
    task = voila.make("floor-positioning").task
    states = task.sample_initial_states(40, generator=torch.Generator().manual_seed(3)).double()
    report = optimum_report(task, states, batch_size=16, progress=False)
    per_state = optimum_values(task, states)
    best = report["first_action_blind"]["action"]
    means = per_state["first_action"].mean(dim=0)
    assert best == int(means.argmax())
    assert report["first_action_blind"]["mean"] == pytest.approx(means.max().item())
    # one action for all states is worth less than choosing per state
    assert report["first_action_blind"]["mean"] < report["observed_from_start"]["mean"]
    with pytest.raises(ValueError, match=r"must be \[M, 2\]"):
        optimum_values(task, torch.zeros(3, 4))
    with pytest.raises(ValueError, match="NaN"):
        optimum_values(task, torch.tensor([[1.0, float("nan")]]))
    with pytest.raises(ValueError, match="in the arena"):
        optimum_values(task, torch.tensor([[2.5, 0.3]]))


def test_optimum_command(tmp_path, capsys):
    out = tmp_path / "optimum.json"
    assert main(["optimum", "floor-positioning", "--samples", "8", "--episodes", "3", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["test states"]["states"] == 3 and report["b_0"]["states"] == 8
    assert "bound on any policy" in capsys.readouterr().out
    import toy_problem
    from voila.problems import register

    register(toy_problem.SPEC, replace=True)
    assert main(["optimum", toy_problem.NAME]) == 2
    assert "has no exact bound analysis; problems with one: floor-positioning" in capsys.readouterr().err
