"""State kinds in the learned transition model: static dims copied, angles wrapped, categorical rounded."""

import json
import math
import shutil

import pytest
import torch

import toy_problem
import voila
from voila.problems import register
from voila.belief import wrap_angle
from voila.learning import FAST, load_world_model, train_world_model
from voila.learning.config import ComponentConfig
from voila.learning.data import collect, collect_problem
from voila.learning.nets import Normalizer
from voila.learning.io import CorruptFileError
from voila.learning.world_model import StateLayout, model_observation_view, model_state_kinds
from voila.pomdp import Task, WorldModel, linear_view


def tiny(transition_steps=300, other_steps=40):
    c = lambda w, s, b=128: ComponentConfig(width=w, num_layers=2, steps=s, batch_size=b, lr=2e-3, warmup_steps=10)  # noqa: E731
    return FAST.replace(
        profile="tiny",
        transition_diffusion=c(64, transition_steps), transition_distilled=c(64, transition_steps),
        observation_mean=c(32, other_steps), observation_diffusion=c(32, other_steps),
        observation_distilled=c(32, other_steps),
        likelihood=c(32, other_steps, 32), autoencoder=c(32, other_steps, 32),
        distill_ode_steps=4, distill_targets_per_row=1)


pytestmark = pytest.mark.usefixtures("one_thread")


# --- the layout itself: exact --------------------------------------------------------------------


def test_layout_copies_static_wraps_angles_rounds_categorical():
    layout = StateLayout(("continuous", "static", "angle", "categorical"))
    assert layout.dynamic == [0, 2, 3] and layout.x_dim == 3
    s = torch.tensor([[0.5, 0.123456789, 3.0, 2.0], [-1.0, -0.8, -3.1, 0.0]], dtype=torch.float64)
    s2 = torch.tensor([[0.6, 0.123456789, -3.0, 3.0], [-1.5, -0.8, 3.1, 1.0]], dtype=torch.float64)
    delta = layout.delta(s, s2)
    assert delta.shape == (2, 3)
    assert torch.allclose(delta[:, 1], torch.tensor([2 * math.pi - 6.0, 6.2 - 2 * math.pi], dtype=torch.float64))
    step = layout.step(s, torch.tensor([[0.1, 0.4, 0.6], [0.0, -0.3, -0.49]]))
    assert torch.equal(step[:, 1], s[:, 1])  # static: bitwise
    assert torch.equal(step[:, 3], torch.tensor([3.0, 0.0], dtype=torch.float64))  # categorical: rounded
    assert torch.allclose(step[:, 2], wrap_angle(torch.tensor([3.4, -3.4], dtype=torch.float64)))
    assert bool(((step[:, 2] >= -math.pi) & (step[:, 2] < math.pi)).all())
    assert step.dtype == torch.float64 and torch.equal(step[:, 0], s[:, 0] + torch.tensor([0.1, 0.0]).double())
    # all continuous: exactly s + delta, as before state kinds existed
    plain = StateLayout(("continuous", "continuous"))
    d = torch.randn(5, 2)
    x = torch.randn(5, 2, dtype=torch.float64)
    assert torch.equal(plain.step(x, d), x + d.double())
    with pytest.raises(ValueError, match="unknown state kinds"):
        StateLayout(("continuous", "spin"))
    with pytest.raises(ValueError, match="every state dimension is static"):
        StateLayout(("static",))
    assert model_state_kinds({"state_dim": 2}) == ("continuous", "continuous")  # models from before


def test_normalizer_of_a_constant_column_does_not_blow_up():
    # float32 rounding gives a constant 0.8 column a std of ~6e-8, not 0
    x = torch.cat([torch.full((47_500, 1), 0.8), torch.randn(47_500, 1)], dim=1)
    n = Normalizer(2).fit(x)
    assert float(n.std[0]) == 1.0 and 0.9 < float(n.std[1]) < 1.1
    assert float(n(torch.tensor([[-0.8, 0.0]]))[0, 0]) == pytest.approx(-1.6, abs=1e-6)


# --- trained on the toy corridor: g (static, one value in the training split) never moves --------


@pytest.fixture(scope="module")
def toy_model(tmp_path_factory):
    register(toy_problem.SPEC, replace=True)
    problem = voila.make(toy_problem.NAME, split="train")
    data = collect_problem(problem, 3000, seed=0)
    g = data.states[:, 1]
    assert bool((g == g[0]).all()) and float(g[0]) == pytest.approx(0.8)  # the train split: g = 0.8 only
    out = tmp_path_factory.mktemp("toy")
    torch.manual_seed(0)
    train_world_model(data, out, tiny())
    return out, data


def test_toy_model_keeps_the_static_dimension_and_moves_x(toy_model):
    out, data = toy_model
    assert json.loads((out / "model.json").read_text())["state_kinds"] == ["continuous", "static"]
    wm = load_world_model(out)
    assert wm.state_kinds == ("continuous", "static") and wm.f_T.x_dim == 1
    g = torch.Generator().manual_seed(0)
    n = 3000
    x = -0.2 + 0.4 * torch.rand(n, generator=g, dtype=torch.float64)
    goal = torch.where(torch.rand(n, generator=g) < 0.5, -0.8, 0.8).double()  # -0.8: never in the data
    s = torch.stack([x, goal], dim=1)
    a = torch.arange(n) % 3
    s2 = wm.sample_next_states(s, a, torch.Generator().manual_seed(1))
    assert torch.equal(s2[:, 1], s[:, 1])  # bitwise, for the seen and the unseen goal alike
    dx = s2[:, 0] - s[:, 0]
    assert bool(torch.isfinite(dx).all()) and float(dx.abs().max()) < 1.0  # no blow-up from a zero-variance input
    # true moves: -0.1, 0, +0.1 with sd 0.02; the seen goal's means within 0.03 of them
    seen = goal > 0
    for action, move in ((0, -0.1), (1, 0.0), (2, 0.1)):
        mean = float(dx[seen & (a == action)].mean())
        assert abs(mean - move) < 0.03, (action, mean)
    # a chain of steps keeps g too
    for _ in range(10):
        s = wm.sample_next_states(s, a, g)
    assert torch.equal(s[:, 1], goal)


# --- an angle dimension: learned on the wrapped delta, samples in [-pi, pi) ----------------------


class SpinWorld(WorldModel):
    """State (theta, v): theta turns by +-0.4 rad (actions 0, 1) plus N(0, 0.05^2), wrapped; v = 0.5 * v
    + N(0, 0.1^2); o = (cos theta, sin theta, v) + N(0, 0.05^2)."""

    state_dim, obs_shape, num_actions = 2, (3,), 2

    def sample_next_states(self, states, actions, generator=None):
        noise = torch.randn(states.shape, generator=generator, dtype=states.dtype)
        theta = wrap_angle(states[:, 0] + 0.8 * actions.to(states.dtype) - 0.4 + 0.05 * noise[:, 0])
        return torch.stack([theta, 0.5 * states[:, 1] + 0.1 * noise[:, 1]], dim=1)

    def sample_observations(self, next_states, actions, generator=None):
        o = torch.stack([next_states[:, 0].cos(), next_states[:, 0].sin(), next_states[:, 1]], dim=1)
        return o + 0.05 * torch.randn(o.shape, generator=generator, dtype=o.dtype)

    def log_likelihood(self, next_states, actions, observations):
        raise NotImplementedError


class SpinTask(Task):
    discount, max_steps, num_actions = 0.99, 50, 2

    def sample_initial_states(self, n, generator=None, device=None):
        return torch.stack([(torch.rand(n, generator=generator) * 2 - 1) * math.pi, torch.zeros(n)], dim=1)

    def reward(self, states, actions, next_states):
        return torch.zeros(states.shape[0])

    def is_terminal(self, next_states):
        return torch.zeros(next_states.shape[0], dtype=torch.bool)


def test_angle_samples_stay_wrapped_and_turn_across_pi(tmp_path):
    data = collect(SpinWorld(), SpinTask(), 3000, seed=0, num_envs=60, problem="spin",
                   state_kinds=("angle", "continuous"))
    torch.manual_seed(0)
    train_world_model(data, tmp_path / "m", tiny())
    wm = load_world_model(tmp_path / "m")
    assert wm.state_kinds == ("angle", "continuous") and wm.f_T.x_dim == 2
    n = 2000
    g = torch.Generator().manual_seed(0)
    theta = torch.where(torch.arange(n) % 2 == 0, math.pi - 0.1, -math.pi + 0.1).double()  # next to the seam
    s = torch.stack([theta, torch.zeros(n, dtype=torch.float64)], dim=1)
    a = (torch.arange(n) // 2) % 2
    s2 = wm.sample_next_states(s, a, g)
    assert bool(((s2[:, 0] >= -math.pi) & (s2[:, 0] < math.pi)).all())
    # the turn, measured on the circle, is the true +-0.4 (within 0.1) whether or not it crosses pi
    turn = wrap_angle(s2[:, 0] - s[:, 0])
    for action, move in ((0, -0.4), (1, 0.4)):
        mean = float(turn[a == action].mean())
        assert abs(mean - move) < 0.1, (action, mean)
    crossing = (a == 1) & (theta > 0)  # pi - 0.1 turning by +0.4: lands near -pi + 0.3
    assert float((s2[crossing, 0] < 0).float().mean()) > 0.9
    for _ in range(20):  # many steps: still wrapped
        s = wm.sample_next_states(s, a, g)
    assert bool(((s[:, 0] >= -math.pi) & (s[:, 0] < math.pi)).all())
    # a model.json from before state kinds were recorded reads as all continuous: s' = s + delta
    old = tmp_path / "old"
    shutil.copytree(tmp_path / "m", old)
    meta = json.loads((old / "model.json").read_text())
    del meta["state_kinds"]
    (old / "model.json").write_text(json.dumps(meta))
    unwrapped = load_world_model(old)
    assert unwrapped.state_kinds == ("continuous", "continuous")
    s = torch.stack([theta, torch.zeros(n, dtype=torch.float64)], dim=1)
    plain = unwrapped.sample_next_states(s, a, torch.Generator().manual_seed(5))
    wrapped = wm.sample_next_states(s, a, torch.Generator().manual_seed(5))
    assert torch.allclose(wrap_angle(plain[:, 0]), wrapped[:, 0], atol=1e-6) and torch.equal(plain[:, 1], wrapped[:, 1])
    assert float((plain[crossing, 0] > math.pi).float().mean()) > 0.9  # unwrapped, it leaves [-pi, pi)


# --- observation views: the observation side sees only what the sensor depends on ----------------


class SpinCompass(SpinWorld):
    """SpinWorld with a compass that reads theta alone: o = (cos theta, sin theta) + N(0, 0.05^2)."""

    obs_shape = (2,)

    def sample_observations(self, next_states, actions, generator=None):
        o = torch.stack([next_states[:, 0].cos(), next_states[:, 0].sin()], dim=1)
        return o + 0.05 * torch.randn(o.shape, generator=generator, dtype=o.dtype)


def test_observation_models_see_only_the_observed_dimensions(tmp_path):
    data = collect(SpinCompass(), SpinTask(), 3000, seed=0, num_envs=60, problem="compass",
                   state_kinds=("angle", "continuous"), observation_view=linear_view(2, {0: 1.0}))
    assert data.header["observation_view"] == [[1.0, 0.0]]
    torch.manual_seed(0)
    train_world_model(data, tmp_path / "m", tiny(other_steps=300))
    assert json.loads((tmp_path / "m" / "model.json").read_text())["observation_view"] == [[1.0, 0.0]]
    wm = load_world_model(tmp_path / "m")
    assert wm.f_Z.cond_dim == 1 and wm.l.state_dim == 1 and wm.f_T.cond_dim == 2
    n = 400
    theta = (torch.rand(n, generator=torch.Generator().manual_seed(1)) * 2 - 1) * math.pi
    a = torch.zeros(n, dtype=torch.long)
    slow, fast = (torch.stack([theta, torch.full((n,), v)], dim=1) for v in (0.0, 3.0))
    # v is not seen: the same draws and the same scores whatever v
    assert torch.equal(wm.sample_latents(slow, a, torch.Generator().manual_seed(2)),
                       wm.sample_latents(fast, a, torch.Generator().manual_seed(2)))
    o = SpinCompass().sample_observations(slow, a, torch.Generator().manual_seed(3)).float()
    assert torch.equal(wm.log_likelihood(slow, a, o), wm.log_likelihood(fast, a, o))
    # and theta is: the state that made o beats one a radian away
    off = torch.stack([wrap_angle(theta + 1.0), torch.zeros(n)], dim=1)
    assert float((wm.log_likelihood(slow, a, o) > wm.log_likelihood(off, a, o)).float().mean()) > 0.9
    for bad, message in ((((1.0, 0.0, 0.0),), "rows of 2 coefficients"), (((0.0, 0.0),), "a row of zeros"),
                         (((math.nan, 1.0),), "finite numbers")):
        with pytest.raises(ValueError, match=message):
            collect(SpinCompass(), SpinTask(), 100, observation_view=bad)
    with pytest.raises(ValueError, match=r"state dimensions \[2\], outside 0\.\.1"):
        linear_view(2, {2: 1.0})


def test_model_descriptions_name_their_view_or_the_dimensions_of_older_ones():
    """A description written before views (``observed_dims``) reads as the selection matrix of those
    dimensions; none, as no view; a view of the wrong width or with a NaN, as a corrupt file."""
    assert torch.equal(model_observation_view({"state_dim": 3, "observed_dims": [2, 0]}),
                       torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]))
    assert model_observation_view({"state_dim": 3, "observed_dims": None}) is None
    view = model_observation_view({"state_dim": 2, "observation_view": [[1.0, -1.0]], "observed_dims": [0]})
    assert torch.equal(view, torch.tensor([[1.0, -1.0]]))  # the view wins over the old field
    for bad in ([[1.0, 0.0, 0.0]], [[math.nan, 1.0]]):
        with pytest.raises(CorruptFileError, match="observation_view"):
            model_observation_view({"state_dim": 2, "observation_view": bad})


class Slider(WorldModel):
    """Two positions (p, q) drifting together by N(0, 0.1^2) a step; a sensor reads their
    difference: o = p - q + N(0, 0.05^2)."""

    state_dim, obs_shape, num_actions = 2, (1,), 1

    def sample_next_states(self, states, actions, generator=None):
        step = 0.1 * torch.randn(states.shape[0], 1, generator=generator, dtype=states.dtype)
        return states + step

    def sample_observations(self, next_states, actions, generator=None):
        d = next_states[:, :1] - next_states[:, 1:]
        return d + 0.05 * torch.randn(d.shape, generator=generator, dtype=d.dtype)

    def log_likelihood(self, next_states, actions, observations):
        d = next_states[:, 0] - next_states[:, 1]
        return -0.5 * ((observations[:, 0] - d) / 0.05) ** 2


class SliderTask(Task):
    num_actions, discount, max_steps = 1, 0.9, 20

    def sample_initial_states(self, n, generator=None, device=None):
        return torch.rand(n, 2, generator=generator) * 2 - 1

    def reward(self, states, actions, next_states):
        return torch.zeros(states.shape[0])

    def is_terminal(self, next_states):
        return torch.zeros(next_states.shape[0], dtype=torch.bool)


def test_observation_models_see_the_view_of_the_state_a_problem_declares(tmp_path):
    """With the view p - q, f_Z and l see the difference alone: a shift of both positions changes no
    draw and no score, and the state that made o beats one whose difference is 0.3 off."""
    data = collect(Slider(), SliderTask(), 3000, seed=0, num_envs=60, problem="slider",
                   observation_view=linear_view(2, {0: 1.0, 1: -1.0}))
    torch.manual_seed(0)
    train_world_model(data, tmp_path / "m", tiny(other_steps=300))
    wm = load_world_model(tmp_path / "m")
    assert wm.f_Z.cond_dim == 1 and wm.l.state_dim == 1 and wm.f_T.cond_dim == 2
    g = torch.Generator().manual_seed(1)
    n = 400
    s = (torch.randint(-8, 9, (n, 2), generator=g) / 8).float()  # multiples of 1/8: p - q exact after the shift
    shifted = s + 1.0
    a = torch.zeros(n, dtype=torch.long)
    assert torch.equal(wm.observed_states(s), (s[:, :1] - s[:, 1:]))
    assert torch.equal(wm.sample_latents(s, a, torch.Generator().manual_seed(2)),
                       wm.sample_latents(shifted, a, torch.Generator().manual_seed(2)))
    o = Slider().sample_observations(s, a, torch.Generator().manual_seed(3)).float()
    assert torch.equal(wm.log_likelihood(s, a, o), wm.log_likelihood(shifted, a, o))
    off = s + torch.tensor([0.3, 0.0])
    assert float((wm.log_likelihood(s, a, o) > wm.log_likelihood(off, a, o)).float().mean()) > 0.9
