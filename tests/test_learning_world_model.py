"""The learned WorldModel: interface, save/load round trips, bfloat16, corrupt files, resume, images."""

import dataclasses
import json
import math

import pytest
import torch

import voila
from voila.belief import ParticleBelief
from voila.learning import FAST, load_world_model, train_world_model
from voila.learning.config import ComponentConfig
from voila.learning.data import collect
from voila.learning.io import CorruptFileError, read_json, read_tensors, write_json, write_tensors
from voila.learning.nets import ConditionedMLP
from voila.learning.trainer import fit
from voila.pomdp import Task, WorldModel


def tiny(steps=120, lik_steps=60, ae_steps=120, **extra):
    c = lambda w, s, b=128: ComponentConfig(width=w, num_layers=2, steps=s, batch_size=b, lr=2e-3, warmup_steps=10)  # noqa: E731
    return FAST.replace(
        profile="tiny",
        transition_diffusion=c(64, steps), transition_distilled=c(64, steps),
        observation_mean=c(64, steps), observation_diffusion=c(64, steps), observation_distilled=c(64, steps),
        likelihood=c(32, lik_steps, 32), autoencoder=c(64, ae_steps, 32),
        distill_ode_steps=4, distill_targets_per_row=1, latent_dim=8, **extra)


@pytest.fixture(scope="module")
def fp_model(tmp_path_factory):
    p = voila.make("floor-positioning")
    data = collect(p.true_model, p.task, 4000, seed=1, num_envs=64, problem=p.name)
    out = tmp_path_factory.mktemp("fp")
    summary = train_world_model(data, out, tiny())
    return out, summary


def test_training_writes_every_component(fp_model):
    out, summary = fp_model
    for name in ("transition_diffusion", "transition_distilled", "observation_diffusion", "observation_distilled",
                 "likelihood"):
        assert (out / f"{name}.safetensors").is_file() and (out / f"{name}.json").is_file()
        rows = [json.loads(x) for x in (out / "logs" / f"{name}.jsonl").read_text().splitlines()]
        assert rows[-1]["step"] > rows[0]["step"] and all(math.isfinite(r["loss"]) for r in rows)
    assert not list((out / "checkpoints").glob("*.ckpt.safetensors"))
    assert summary["total_train_time_s"] > 0 and set(summary["components_s"]) >= {"likelihood"}
    # a rerun finds everything trained and skips it
    again = train_world_model(__import__("voila.learning.data", fromlist=["x"]).collect(
        voila.make("floor-positioning").true_model, voila.make("floor-positioning").task, 4000, seed=1,
        num_envs=64, problem="floor-positioning"), out, tiny())
    assert again["components_s"] == summary["components_s"]


def test_interface_shapes_dtypes_and_determinism(fp_model):
    out, _ = fp_model
    wm = voila.load_world_model(out)
    assert isinstance(wm, WorldModel) and (wm.state_dim, wm.obs_shape, wm.num_actions) == (2, (4,), 9)
    s = torch.rand(50, 2, dtype=torch.float64)
    a = torch.randint(9, (50,))
    s2 = wm.sample_next_states(s, a, torch.Generator().manual_seed(0))
    assert s2.shape == (50, 2) and s2.dtype == torch.float64
    assert torch.equal(s2, wm.sample_next_states(s, a, torch.Generator().manual_seed(0)))
    o = wm.sample_observations(s2.float(), a, torch.Generator().manual_seed(0))
    assert o.shape == (50, 4) and o.dtype == torch.float32
    ll = wm.log_likelihood(s2.float(), a, o)
    assert ll.shape == (50,) and ll.dtype == torch.float32 and bool(torch.isfinite(ll).all())
    s2.add_(1.0)  # returned tensors are ordinary tensors (not inference tensors): in-place works
    o.mul_(2.0)
    with pytest.raises(ValueError, match="shape"):
        wm.sample_next_states(torch.rand(5, 3), torch.zeros(5, dtype=torch.int64))
    with pytest.raises(ValueError, match="outside the valid range"):
        wm.sample_next_states(torch.rand(5, 2), torch.full((5,), 9))


def test_round_trip_and_bfloat16(fp_model):
    out, _ = fp_model
    a_wm, b_wm = load_world_model(out), load_world_model(out)
    bf = load_world_model(out, dtype="bfloat16")
    s = torch.rand(200, 2)
    a = torch.randint(9, (200,))
    x1 = a_wm.sample_next_states(s, a, torch.Generator().manual_seed(5))
    assert torch.equal(x1, b_wm.sample_next_states(s, a, torch.Generator().manual_seed(5)))
    xb = bf.sample_next_states(s, a, torch.Generator().manual_seed(5))
    assert xb.dtype == torch.float32 and float((xb - x1).abs().max()) < 5e-3
    ob = bf.sample_observations(s, a, torch.Generator().manual_seed(5))
    of = a_wm.sample_observations(s, a, torch.Generator().manual_seed(5))
    assert float((ob - of).abs().max()) < 0.05
    with pytest.raises(ValueError, match="float32 or bfloat16"):
        load_world_model(out, dtype=torch.float16)
    d = load_world_model(out, sampler="diffusion", ode_steps=3)
    assert d.sample_next_states(s, a).shape == (200, 2)


def test_large_batches_run_in_chunks_with_the_same_results(fp_model, monkeypatch):
    out, _ = fp_model
    wm = load_world_model(out, sampler="distilled")
    diffusion = load_world_model(out, sampler="diffusion", ode_steps=3)
    s, a = torch.rand(1000, 2), torch.randint(9, (1000,))

    def outputs():
        o = wm.sample_observations(s, a, torch.Generator().manual_seed(3))
        return (wm.sample_next_states(s, a, torch.Generator().manual_seed(3)), o, wm.log_likelihood(s, a, o),
                diffusion.sample_next_states(s, a, torch.Generator().manual_seed(3)))

    whole = outputs()
    calls = []
    net = wm.f_T.net
    monkeypatch.setattr(net, "forward", lambda x, act, f=net.forward: calls.append(x.shape[0]) or f(x, act))
    monkeypatch.setattr("voila.learning.world_model.CPU_CALL_ELEMENTS", 64 * 96)  # 96 rows of the 64-wide nets
    chunked = outputs()
    assert calls == [96] * 10 + [40]
    for x, y in zip(whole, chunked):
        assert x.shape == y.shape and torch.allclose(x, y, atol=1e-5)


class HiddenContext(WorldModel):
    """A model with its likelihood context hidden (the base class's: C = 0, l computed whole)."""

    def __init__(self, inner: WorldModel):
        self.inner = inner
        self.state_dim, self.obs_shape, self.num_actions = inner.state_dim, inner.obs_shape, inner.num_actions

    def sample_next_states(self, states, actions, generator=None):
        return self.inner.sample_next_states(states, actions, generator)

    def sample_observations(self, next_states, actions, generator=None):
        return self.inner.sample_observations(next_states, actions, generator)

    def log_likelihood(self, next_states, actions, observations):
        return self.inner.log_likelihood(next_states, actions, observations)


def test_the_likelihood_context_gives_the_same_likelihood_and_the_same_plan(fp_model):
    """l(s', a, x) from mu(s', a) computed once equals l computed whole; the planner, which keeps
    the context per branch reference and per successor, plans the same tree as without it."""
    out, _ = fp_model
    wm = load_world_model(out)
    g = torch.Generator().manual_seed(5)
    s, a = torch.rand(300, 2, generator=g), torch.randint(9, (300,), generator=g)
    x = wm.sample_latents(s, a, g)
    context = wm.likelihood_context(s, a)
    assert context.shape == (300, 4) and context.dtype == torch.float32
    assert torch.allclose(wm.context_log_likelihood(s, a, x, context), wm.latent_log_likelihood(s, a, x), atol=1e-5)
    with pytest.raises(ValueError, match=r"context must be \[300, 4\] \(likelihood_context\), got \[300, 3\]"):
        wm.context_log_likelihood(s, a, x, context[:, :3])
    hidden = HiddenContext(wm)
    assert hidden.likelihood_context(s, a).shape == (300, 0)
    assert torch.equal(hidden.context_log_likelihood(s, a, x, hidden.likelihood_context(s, a)), wm.latent_log_likelihood(s, a, x))

    p = voila.make("floor-positioning")
    belief = p.initial_belief(500, generator=torch.Generator().manual_seed(0))
    config = voila.VOPPConfig(simulations=768, num_parallel_sims=96, max_depth=6, seed=3)
    plans = []
    for model in (wm, hidden):
        planner = voila.VOPP(p.task, model, config)
        action, info = planner.plan(belief, time_budget_s=60.0)
        plans.append((action, info["root_q"], info["root_visits"], info["tree_nodes"]))
        assert planner.tree["context"].shape[1] == (4 if model is wm else 0)
    assert plans[0][0] == plans[1][0] and plans[0][2] == plans[1][2] and plans[0][3] == plans[1][3]
    assert max(abs(q - r) for q, r in zip(plans[0][1], plans[1][1])) < 1e-4


def test_particle_filter_runs_on_the_learned_model(fp_model):
    out, _ = fp_model
    wm = load_world_model(out)
    p = voila.make("floor-positioning")
    belief = p.initial_belief(300, generator=torch.Generator().manual_seed(0))
    obs = p.true_model.sample_observations(torch.tensor([[1.0, 0.3]]), torch.tensor([4]))
    b2 = belief.update(wm, 4, obs[0])
    assert isinstance(b2, ParticleBelief) and b2.num_particles == 300 and math.isfinite(b2.effective_sample_size())


def test_corrupt_and_missing_components(fp_model, tmp_path):
    import shutil

    out, _ = fp_model
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    t, meta = read_tensors(bad / "likelihood.safetensors")
    key = next(k for k in t if k.endswith("weight"))
    t[key] = t[key].clone()
    t[key].view(-1)[0] = float("nan")
    digest = write_tensors(bad / "likelihood.safetensors", t, meta)
    write_json(bad / "likelihood.json", {**read_json(bad / "likelihood.json"), "sha256": digest})  # NaN trained in
    with pytest.raises(ValueError, match="NaN"):
        load_world_model(bad)
    raw = (out / "likelihood.safetensors").read_bytes()
    (bad / "likelihood.safetensors").write_bytes(raw[:100])
    with pytest.raises(CorruptFileError, match="likelihood.safetensors"):
        load_world_model(bad)
    (bad / "likelihood.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match="likelihood"):
        load_world_model(bad)
    shutil.copy(out / "likelihood.safetensors", bad / "likelihood.safetensors")
    shutil.copy(out / "likelihood.json", bad / "likelihood.json")
    cfg = json.loads((bad / "model.json").read_text())
    cfg["train_config"]["likelihood"]["width"] = 48
    (bad / "model.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="shape"):
        load_world_model(bad)
    (bad / "model.json").write_text("{not json")
    with pytest.raises(CorruptFileError, match="not valid JSON"):
        load_world_model(bad)
    with pytest.raises(FileNotFoundError):
        load_world_model(tmp_path / "nowhere")


def test_resume_after_interruption_matches_uninterrupted(tmp_path):
    g = torch.Generator().manual_seed(0)
    x = torch.randn(512, 3, generator=g)
    a = torch.randint(2, (512,), generator=g)
    y = (x ** 2).sum(1, keepdim=True)
    cfg = ComponentConfig(width=32, num_layers=2, steps=60, batch_size=32, lr=1e-2, warmup_steps=5)

    def make():
        torch.manual_seed(0)
        return ConditionedMLP(3, 2, 1, 32, 2)

    ref = make()
    fit("c", ref, lambda i, gen: ((ref(x[i], a[i]) - y[i]) ** 2).mean(), 512, cfg, tmp_path / "ref")
    m = make()
    calls = {"n": 0}

    def interrupted(i, gen):
        calls["n"] += 1
        if calls["n"] == 41:
            raise KeyboardInterrupt
        return ((m(x[i], a[i]) - y[i]) ** 2).mean()

    with pytest.raises(KeyboardInterrupt):
        fit("c", m, interrupted, 512, cfg, tmp_path / "run", checkpoint_every_s=0.0)
    assert (tmp_path / "run" / "checkpoints" / "c.ckpt.safetensors").is_file()
    m2 = make()  # a fresh process: new module, resumes from step 40
    fit("c", m2, lambda i, gen: ((m2(x[i], a[i]) - y[i]) ** 2).mean(), 512, cfg, tmp_path / "run")
    for (k, v), (_, w) in zip(ref.state_dict().items(), m2.state_dict().items()):
        assert torch.allclose(v, w, atol=1e-6), k
    steps = [json.loads(r)["step"] for r in (tmp_path / "run" / "logs" / "c.jsonl").read_text().splitlines()]
    assert steps == sorted(steps) and len(steps) == len(set(steps))


def test_fit_keeps_an_exponential_moving_average_of_the_weights_through_a_resume(tmp_path):
    g = torch.Generator().manual_seed(1)
    x = torch.randn(256, 2, generator=g)
    y = x @ torch.tensor([[2.0], [-1.0]])
    cfg = ComponentConfig(width=8, num_layers=1, steps=40, batch_size=32, lr=5e-2, warmup_steps=2, ema=0.9)

    def make():
        torch.manual_seed(0)
        return ConditionedMLP(2, 1, 1, 8, 1)

    trajectory = []
    plain = make()

    def recording(i, gen):  # the weights each step starts from
        trajectory.append([p.detach().clone() for p in plain.parameters()])
        return ((plain(x[i], torch.zeros(32, dtype=torch.long)) - y[i]) ** 2).mean()

    fit("c", plain, recording, 256, dataclasses.replace(cfg, ema=0.0), tmp_path / "plain")
    trajectory.append([p.detach().clone() for p in plain.parameters()])  # after the last step
    expected = [w.clone() for w in trajectory[0]]
    for weights in trajectory[1:]:
        expected = [0.9 * e + 0.1 * w for e, w in zip(expected, weights)]
    averaged = make()
    fit("c", averaged, lambda i, gen: ((averaged(x[i], torch.zeros(32, dtype=torch.long)) - y[i]) ** 2).mean(), 256,
        cfg, tmp_path / "ema")
    for got, want, last in zip(averaged.parameters(), expected, trajectory[-1]):
        assert torch.allclose(got, want, atol=1e-5) and not torch.allclose(got, last, atol=1e-3)
    resumed, calls = make(), {"n": 0}

    def interrupted(i, gen):
        calls["n"] += 1
        if calls["n"] == 25:
            raise KeyboardInterrupt
        return ((resumed(x[i], torch.zeros(32, dtype=torch.long)) - y[i]) ** 2).mean()

    with pytest.raises(KeyboardInterrupt):
        fit("c", resumed, interrupted, 256, cfg, tmp_path / "resumed", checkpoint_every_s=0.0)
    again = make()
    fit("c", again, lambda i, gen: ((again(x[i], torch.zeros(32, dtype=torch.long)) - y[i]) ** 2).mean(), 256, cfg,
        tmp_path / "resumed")
    for got, want in zip(again.parameters(), averaged.parameters()):
        assert torch.allclose(got, want, atol=1e-6)
    with pytest.raises(ValueError, match="ema must be in"):
        fit("c", make(), lambda i, gen: torch.zeros(()), 256, dataclasses.replace(cfg, ema=1.0), tmp_path / "bad")



def test_keep_best_saves_the_weights_of_the_lowest_held_out_loss_through_a_resume(tmp_path):
    """Training pulls w to 1, the held-out loss is lowest at w = 0.5: the saved w is the logged w
    nearest 0.5, not the last one; a run interrupted after that row resumes to the same weights."""
    cfg = ComponentConfig(width=1, num_layers=1, steps=60, batch_size=4, lr=0.05, warmup_steps=1, keep_best=True)

    def run(directory, interrupt_at=None, keep_best=True):
        module = torch.nn.Linear(1, 1, bias=False)
        torch.nn.init.zeros_(module.weight)
        seen, calls = [], {"n": 0}

        def loss(i, gen):
            calls["n"] += 1
            if calls["n"] == interrupt_at:
                raise KeyboardInterrupt
            return (module.weight[0, 0] - 1.0) ** 2

        def heldout(gen):
            seen.append(float(module.weight[0, 0]))
            return (module.weight[0, 0] - 0.5) ** 2

        fit("w", module, loss, 8, dataclasses.replace(cfg, keep_best=keep_best), directory, log_every=1,
            heldout=heldout, checkpoint_every_s=0.0)
        return float(module.weight[0, 0]), seen

    best, seen = run(tmp_path / "best")
    last, _ = run(tmp_path / "last", keep_best=False)
    assert last > 0.9 and min(seen, key=lambda w: abs(w - 0.5)) == best and abs(best - 0.5) < 0.05
    summary = json.loads((tmp_path / "best" / "w.json").read_text())["training"]
    assert summary["best_heldout_loss"] == pytest.approx((best - 0.5) ** 2)
    stop = next(i for i, w in enumerate(seen) if w > 0.8) + 1  # interrupted well after the best row
    with pytest.raises(KeyboardInterrupt):
        run(tmp_path / "resumed", interrupt_at=stop)
    resumed, _ = run(tmp_path / "resumed")
    assert resumed == best
    with pytest.raises(ValueError, match="keep_best needs held-out rows"):
        fit("w", torch.nn.Linear(1, 1), lambda i, gen: torch.zeros(()), 8, cfg, tmp_path / "none")
    nan_module = torch.nn.Linear(1, 1)
    with pytest.raises(FloatingPointError, match="no finite held-out loss"):
        fit("w", nan_module, lambda i, gen: nan_module.weight.sum() ** 2, 8, cfg, tmp_path / "nan",
            heldout=lambda gen: torch.tensor(float("nan")))


# --- image observations (no registered image problem yet: a synthetic one) -----------------------


def test_train_on_cuda_without_cuda_is_a_one_line_error(tmp_path, capsys):
    from voila.cli import main

    out = tmp_path / "m"
    assert main(["train", "floor-positioning", "--data", str(tmp_path / "nothing"), "--out", str(out),
                 "--device", "cuda"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no CUDA" in err and "--device cpu" in err, err
    assert not out.exists()  # checked before anything is read or written
    assert main(["train", "floor-positioning", "--data", str(tmp_path / "nothing"), "--out", str(out),
                 "--device", "tpu"]) == 2
    assert "use cpu, cuda or cuda:N" in capsys.readouterr().err


def test_training_on_an_explicit_cpu_device_matches_the_default(tmp_path):
    p = voila.make("floor-positioning")
    data = collect(p.true_model, p.task, 4000, seed=1, num_envs=64, problem=p.name)
    cfg = tiny(steps=20, lik_steps=10)
    train_world_model(data, tmp_path / "a", cfg)
    summary = train_world_model(data, tmp_path / "b", cfg, device=torch.device("cpu"))
    assert summary["device"] == "cpu"
    for name in ("transition_distilled", "observation_distilled", "likelihood"):
        a, _ = read_tensors(tmp_path / "a" / f"{name}.safetensors")
        b, _ = read_tensors(tmp_path / "b" / f"{name}.safetensors")
        assert all(torch.equal(a[k], b[k]) for k in a), name
