import matplotlib.image as mpimg
import matplotlib.pyplot as plt
import pytest
import torch

import voila
from voila.experiments.plots import (
    belief_figure, observation_strip_figure, plot_belief_evolution, plot_observation_strip)
from voila.planning import make_planner
from voila.problems import spec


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


def test_observation_strip(tmp_path):
    problem_spec = spec("legged-navigation")
    path = plot_observation_strip("legged-navigation", tmp_path / "strip.png", per_split=3)
    image = mpimg.imread(path)
    assert image.shape[0] > 100 * len(problem_spec.eval_splits)  # one row per evaluation split
    assert image.shape[1] > 3 * 100  # three observations side by side, after the split's label
    assert image[..., :3].std() > 0.05
    with pytest.raises(ValueError, match="floor-positioning"):
        observation_strip_figure("floor-positioning")


def test_belief_figure_shows_image_observations():
    problem = voila.make("legged-navigation", split="config1")
    belief = problem.initial_belief(200, generator=torch.Generator().manual_seed(2))
    planner = make_planner("vopp", problem.task, problem.true_model, seed=0,
                           options={"simulations": 64, "num_parallel_sims": 64})
    result = voila.run_episode(problem, planner, problem.true_model, belief, seed=0, max_steps=3,
                               record_particles=True)
    figure = belief_figure(problem, result)
    shown = [image for ax in figure.axes for image in ax.get_images()]
    assert len(shown) == result.num_steps + 1  # o_0 .. o_T, one beside each panel
    assert all(image.get_array().shape == (32, 32, 3) for image in shown)
    plt.close(figure)


def test_belief_figure_draws_further_particle_clouds_and_the_observation():
    """TargetFinding's panels: the robot's, the asset's and both boxes' particles, and the lidar's
    36 rays from the true pose, as long as the readings."""
    problem = voila.make("target-finding")
    belief = problem.initial_belief(100, generator=torch.Generator().manual_seed(0))
    planner = voila.GreedyPlanner(problem.task, problem.true_model)
    result = voila.run_episode(problem, planner, problem.true_model, belief, seed=1, max_steps=2, record_particles=True)
    figure = belief_figure(problem, result)
    ax = figure.axes[0]
    assert len(ax.collections) >= 4  # the robot's, the asset's and the two boxes' particles
    labels = {text.get_text() for text in figure.legends[0].get_texts()}
    assert {"belief: asset", "belief: box 1 centre", "belief: box 2 centre"} <= labels
    rays = [line for line in ax.get_lines() if line.get_color() == "tab:red"]
    assert len(rays) == 36
    x, y = result.steps[0].state[:2]
    lengths = sorted(float(((line.get_xdata()[1] - x) ** 2 + (line.get_ydata()[1] - y) ** 2) ** 0.5) for line in rays)
    expected = sorted(2.0 * r for r in result.initial_observation)
    assert lengths == pytest.approx(expected, abs=1e-6)
    plt.close(figure)
