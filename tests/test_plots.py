import matplotlib.image as mpimg
import pytest
import torch

import voila
from voila.experiments.plots import plot_belief_evolution


def test_belief_evolution_figure(tmp_path):
    problem = voila.make("floor-positioning")
    belief = problem.initial_belief(500, generator=torch.Generator().manual_seed(0))
    planner = voila.GreedyPlanner(problem.task, problem.true_model)
    result = voila.run_episode(problem, planner, problem.true_model, belief, seed=4, max_steps=6, record_particles=True)
    path = plot_belief_evolution(problem, result, tmp_path / "belief.png", max_panels=4)
    image = mpimg.imread(path)
    assert image.shape[0] > 150 and image.shape[1] > 600  # four panels side by side
    assert image[..., :3].std() > 0.05  # not a blank canvas
    unrecorded = voila.run_episode(problem, planner, problem.true_model, belief, seed=4, max_steps=2)
    with pytest.raises(ValueError, match="record_particles=True"):
        plot_belief_evolution(problem, unrecorded, tmp_path / "x.png")
