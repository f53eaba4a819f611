"""``voila assess``: the learned samplers and likelihood against the simulator, on held-out data.

Everything here reads the problem's description (``ProblemSpec``): distances are in the
problem's state units, radii r come from ``spec.assess_radii``, the static dimensions from
``spec.state_kinds``; nothing assumes deterministic moves or an exact likelihood. "The
simulator" is the world the data was collected in (the dataset's split).

Samplers: the energy distance (Szekely & Rizzo) with the Euclidean norm,
``D(P, Q) = 2 E||X - Y|| - E||X - X'|| - E||Y - Y'||`` (U-statistics for the within-set terms,
so it is unbiased and can dip slightly below 0 when P = Q), per held-out condition (s, a) (or
(s', a) for observations) between K samples of the simulator and K of the model, averaged over
conditions; the simulator against an independent simulator sample gives the floor (0 for
deterministic transitions). Units: those of the state / observation (images: pixels in [0, 1]).

Support of f_T: for each held-out (s, a), the distance from each learned s' to its nearest of K
simulator samples from the same (s, a), beside the same for K fresh simulator samples; a
learned s' farther than r from all of them is "out of the simulator's support" (a move through
a wall the world blocks, a jump the world never makes; a leak of exactly r sits on the
boundary, so a radius below one move catches one-move leaks). Static dimensions
(``state_kinds`` "static" and "parameter") must come out of f_T exactly as they went in.

Likelihood: what the particle filter asks of l, for one observation o (of the true s', a), to
rank candidate states: the true s' against B - 1 shuffled states (the next states of other
held-out rows) and against B - 1 nearby states (at distance r, in random directions of the
non-categorical dimensions); reported as top-1 (the true state scores strictly highest) and
AUC (the chance that it outscores one candidate; 0.5 is chance). This needs no exact
likelihood. Where the simulator has one (:func:`has_exact_likelihood`: its ``log_likelihood``,
called once on one held-out row, does not raise ``NotImplementedError``), the same ranking
with it is the reference, and the rank (Spearman) and linear (Pearson) correlations of l with
it over each observation's candidates are reported; otherwise they are skipped with the reason.
Temperature: per candidate set, the lambda whose particle weights exp(l / lambda) give the true
state the highest mean log-probability among the candidates (the exact likelihood scores ~1, an
l k times too sure ~k); and the same among the true s' and draws of f_T from (s, a), the
particles the filter weighs (:func:`filter_temperature`), which is what to plan and filter with.

Also: image models' autoencoder reconstruction error; the problem's own statistics of
transitions (``ProblemSpec.transition_statistics``, e.g. the share of stumbles), learned against
simulated; and per evaluation split, how often f_T lets through a move the simulator ends in
failure (a wall of a configuration the data may never have shown) and ends a free one, and how
well l picks the true value of the static dimensions (the world configuration) among b_0's.
"""

from __future__ import annotations

import time

import torch

from voila.belief import wrap_angle
from voila.learning.data import Dataset
from voila.learning.world_model import LearnedWorldModel
from voila.pomdp import WorldModel, unchecked
from voila.problems import Problem

DEFAULT_STEPS = (1, 2, 5, 10, 25, 50, 100)
NO_EXACT = ("the simulator's log_likelihood raises NotImplementedError (no exact likelihood): "
            "comparisons with it are skipped")


def energy_distance(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Per-condition energy distance between sample sets ``x [M, K, D]`` and ``y [M, K', D]``: ``-> [M]``."""
    x, y = x.to(torch.float64), y.to(torch.float64)
    k, k2 = x.shape[1], y.shape[1]
    dxy = torch.cdist(x, y).mean(dim=(1, 2))
    dxx = torch.cdist(x, x).sum(dim=(1, 2)) / (k * (k - 1))
    dyy = torch.cdist(y, y).sum(dim=(1, 2)) / (k2 * (k2 - 1))
    return 2 * dxy - dxx - dyy


def has_exact_likelihood(world: WorldModel, held: Dataset) -> bool:
    """Whether ``world`` has an exact log-likelihood, checked once on one held-out row: False when
    its ``log_likelihood`` raises ``NotImplementedError`` (a simulator that can only sample)."""
    try:
        with unchecked():
            world.log_likelihood(held.next_states[:1].double(), held.actions[:1], held.observations[:1])
    except NotImplementedError:
        return False
    return True


def _repeat(x: torch.Tensor, k: int) -> torch.Tensor:
    return x.repeat_interleave(k, dim=0)


def _flat(o: torch.Tensor, image: bool) -> torch.Tensor:
    o = o.reshape(o.shape[0], -1)
    return o.to(torch.float32) / 255.0 if image else o.to(torch.float32)


def _spearman(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Row-wise Spearman correlation of ``[M, B]`` matrices (ties broken by order): ``-> [M]``."""
    ra = a.argsort(dim=1).argsort(dim=1).to(torch.float64)
    rb = b.argsort(dim=1).argsort(dim=1).to(torch.float64)
    return _pearson(ra, rb)


def _pearson(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Row-wise Pearson correlation of ``[M, B]`` matrices: ``-> [M]``."""
    a = a.to(torch.float64) - a.to(torch.float64).mean(dim=1, keepdim=True)
    b = b.to(torch.float64) - b.to(torch.float64).mean(dim=1, keepdim=True)
    return (a * b).sum(1) / (a.norm(dim=1) * b.norm(dim=1)).clamp_min(1e-300)


def _pick(held: Dataset, n: int, g: torch.Generator) -> torch.Tensor:
    """Indices of ``min(n, len(held))`` distinct held-out rows: ``-> [n]``."""
    return torch.randperm(len(held), generator=g)[:n]


def sampler_distances(model: LearnedWorldModel, simulator: WorldModel, held: Dataset, kind: str, conditions: int,
                      samples: int, steps: tuple[int, ...], dtypes: dict[str, LearnedWorldModel], seed: int) -> dict:
    """Energy distances of one sampler ("transition" or "observation") at each ODE step count."""
    g = torch.Generator().manual_seed(seed)
    pick = _pick(held, conditions, g)
    c = held.states[pick] if kind == "transition" else held.next_states[pick]
    a = held.actions[pick]
    M, K = c.shape[0], samples
    cr, ar = _repeat(c, K), _repeat(a, K)

    def draw(wm: WorldModel, dtype=torch.float32) -> torch.Tensor:
        with unchecked():
            if kind == "transition":
                out = wm.sample_next_states(cr.to(dtype), ar, generator=g)
            else:
                out = wm.sample_observations(cr.to(dtype), ar, generator=g)
        return _flat(out, model.image).reshape(M, K, -1)

    sim_a, sim_b = draw(simulator, torch.float64), draw(simulator, torch.float64)
    result = {"conditions": M, "samples_per_condition": K,
              "simulator_floor": float(energy_distance(sim_a, sim_b).mean())}
    for name, wm in dtypes.items():
        result[f"distilled_{name}"] = float(energy_distance(draw(wm), sim_a).mean())
    diff = {str(n): float(energy_distance(draw(model.with_sampler("diffusion", n)), sim_a).mean()) for n in steps}
    result["diffusion_by_ode_steps"] = diff
    best = min(diff.values())
    # the fewest ODE steps whose distance is within 10% (or the floor's noise) of the best step count
    tol = max(0.1 * abs(best), 2 * abs(result["simulator_floor"]), 1e-12)
    result["ode_steps_needed"] = int(min(int(n) for n, v in diff.items() if v <= best + tol))
    result["diffusion_at_needed_steps"] = diff[str(result["ode_steps_needed"])]
    result["distilled_over_diffusion"] = result["distilled_float32"] / max(result["diffusion_at_needed_steps"], 1e-12)
    result["distilled_over_best_diffusion"] = result["distilled_float32"] / max(best, 1e-12)
    units = "state units" if kind == "transition" else "pixels in [0, 1]" if model.image else "observation units"
    result["about"] = {
        "simulator_floor": f"energy distance ({units}) of the simulator to an independent simulator sample",
        "distilled_float32": f"energy distance ({units}) of the one-step (distilled) sampler to the simulator",
        "diffusion_by_ode_steps": f"ODE steps -> energy distance ({units}) of the diffusion sampler to the simulator",
        "ode_steps_needed": "the fewest ODE steps within 10% (or twice the floor) of the best step count",
        "distilled_over_diffusion": "ratio (1 = as good) of the distilled to the diffusion sampler at ode_steps_needed",
    }
    return result


def _state_distances(x: torch.Tensor, y: torch.Tensor, kinds: tuple[str, ...]) -> torch.Tensor:
    """Euclidean distances (angles wrapped) between ``x [M, K, S]`` and ``y [M, K', S]``: ``-> [M, K, K']``."""
    angles = [j for j, kind in enumerate(kinds) if kind == "angle"]
    if not angles:
        return torch.cdist(x, y)
    diff = x[:, :, None] - y[:, None]
    diff[..., angles] = wrap_angle(diff[..., angles])
    return diff.norm(dim=-1)


def transition_support(model: WorldModel, simulator: WorldModel, held: Dataset, kinds: tuple[str, ...],
                       radii: tuple[float, ...], conditions: int, samples: int, seed: int,
                       action_names: tuple[str, ...] = ()) -> dict:
    """Whether ``model``'s next states lie where the simulator's do (see the module docstring):
    ``conditions`` held-out (s, a), ``samples`` = K draws of each sampler per condition.

    ``out_of_support[r]``: the share of learned s' farther than r from every one of K simulator
    s' of the same (s, a), beside the share of K fresh simulator s' (the floor: 0 for
    deterministic worlds, small for stochastic ones at a sensible r). ``static_dims``: whether
    f_T left each static dimension exactly as it was.
    """
    g = torch.Generator().manual_seed(seed)
    pick = _pick(held, conditions, g)
    s, a = held.states[pick], held.actions[pick]
    M, K, S = s.shape[0], samples, s.shape[1]
    sr, ar = _repeat(s, K), _repeat(a, K)
    with unchecked():
        sim = simulator.sample_next_states(sr.double(), ar, generator=g).reshape(M, K, S)
        fresh = simulator.sample_next_states(sr.double(), ar, generator=g).reshape(M, K, S)
        learned_f32 = model.sample_next_states(sr.float(), ar, generator=g)
    learned = learned_f32.double().reshape(M, K, S)
    nearest_learned = _state_distances(learned, sim, kinds).min(dim=2).values  # [M, K]
    nearest_sim = _state_distances(fresh, sim, kinds).min(dim=2).values
    out = {f"{r:g}": {"learned": float((nearest_learned > r).double().mean()),
                    "simulator": float((nearest_sim > r).double().mean())} for r in radii}
    moved = (sim != s[:, None].double()).any(dim=2).all(dim=1)  # [M]: conditions whose every simulator s' moved
    free = {f"{r:g}": {"learned": float((nearest_learned[moved] <= r).double().mean()),
                     "simulator": float((nearest_sim[moved] <= r).double().mean())} for r in radii}
    r0 = min(radii)
    by_action = {(action_names[k] if action_names else str(k)): float((nearest_learned[a == k] > r0).double().mean())
                 for k in range(model.num_actions) if bool((a == k).any())}
    static = [j for j, kind in enumerate(kinds) if kind in ("static", "parameter")]
    return {
        "conditions": M, "samples_per_condition": K, "radii": list(radii),
        "out_of_support": out,
        "free_moves_within": free,
        "free_moves": int(moved.sum()),
        "out_of_support_by_action": {"radius": r0, "learned": by_action},
        "nearest_distance_median": {"learned": float(nearest_learned.median()),
                                    "simulator": float(nearest_sim.median())},
        "static_dims": _static_dims(static, sr, learned_f32, sim.reshape(M * K, S)),
        "about": {
            "out_of_support": "radius r (state units) -> share in [0, 1] of next states farther than r from every "
                              "simulator sample of the same (s, a): of the learned f_T's, and of fresh simulator "
                              "samples (the floor)",
            "free_moves_within": "radius r -> share in [0, 1] of next states within r of the nearest simulator sample, "
                                 "over the conditions where every simulator sample moved the state (free moves)",
            "out_of_support_by_action": "the learned share at the smallest radius, per action name",
            "nearest_distance_median": "median distance (state units) from a next state to its nearest simulator "
                                       "sample of the same (s, a): learned vs fresh simulator samples",
            "static_dims": "whether f_T copies every static state dimension exactly (max change in state units)",
        },
    }


def _static_dims(static: list[int], states: torch.Tensor, learned: torch.Tensor, sim: torch.Tensor) -> dict:
    """Whether next states ``learned`` / ``sim [N, S]`` keep the ``static`` dimensions of ``states [N, S]``."""
    if not static:
        return {"dims": [], "note": "the problem has no static state dimension"}
    change = (learned[:, static] - states[:, static].to(learned.dtype)).abs()
    return {"dims": static,
            "exactly_preserved": bool((change == 0).all()),
            "max_abs_change": float(change.max()),
            "share_of_samples_changed": float((change > 0).any(dim=1).double().mean()),
            "simulator_exactly_preserved": bool((sim[:, static] == states[:, static].double()).all())}


def nearby_states(states: torch.Tensor, kinds: tuple[str, ...], radius: float, count: int,
                  generator: torch.Generator) -> torch.Tensor:
    """``count`` states at distance ``radius`` from each of ``states [M, S]``, in uniformly random
    directions of the non-categorical dimensions (angles wrapped): ``-> [M, count, S]``."""
    movable = torch.tensor([kind != "categorical" for kind in kinds], dtype=states.dtype)
    u = torch.randn(states.shape[0], count, states.shape[1], generator=generator, dtype=states.dtype) * movable
    out = states[:, None] + radius * u / u.norm(dim=2, keepdim=True).clamp_min(1e-12)
    angles = [j for j, kind in enumerate(kinds) if kind == "angle"]
    if angles:
        out[..., angles] = wrap_angle(out[..., angles])
    return out


def _ranking(scores: torch.Tensor) -> dict:
    """Top-1 and AUC of the true state (column 0) among the candidates of ``scores [M, B]``."""
    true, others = scores[:, :1], scores[:, 1:]
    return {"top1": float((others < true).all(dim=1).double().mean()),
            "auc": float(((others < true).double() + 0.5 * (others == true).double()).mean())}


TEMPERATURE_GRID = 2.0 ** torch.linspace(-4, 8, 97, dtype=torch.float64)  # lambda from 1/16 to 256, 2^(1/8) apart


def _temperature(scores: torch.Tensor) -> dict:
    """The lambda that calibrates ``scores [M, B]`` (true state in column 0) among their candidates:
    the minimiser over :data:`TEMPERATURE_GRID` of the cross-entropy ``-mean log softmax(l / lambda)[0]``
    (the filter's weights exp(l / lambda) over these candidates), with that cross-entropy and the
    one at lambda = 1. An exact likelihood scores lambda ~1; ``lam`` is None where l does not
    tell the candidates apart (every lambda alike)."""
    if bool(torch.isnan(scores).any()):
        raise ValueError(f"{int(torch.isnan(scores).sum())} of the {scores.numel()} log-likelihoods are NaN: "
                         "the likelihood is broken (retrain it, or check its inputs)")
    grid = TEMPERATURE_GRID
    nll = -torch.log_softmax(scores.double()[None] / grid[:, None, None], dim=2)[..., 0].mean(dim=1)  # [len(grid)]
    at_1 = float(nll[int(torch.nonzero(grid == 1.0))])
    if float(nll.max() - nll.min()) < 1e-9:
        return {"lam": None, "cross_entropy": at_1, "cross_entropy_at_1": at_1, "at_grid_edge": False}
    best = int(nll.argmin())
    return {"lam": float(grid[best]), "cross_entropy": float(nll[best]), "cross_entropy_at_1": at_1,
            "at_grid_edge": best in (0, len(grid) - 1)}  # the minimum may lie beyond the grid


def filter_temperature(model: WorldModel, scorers: dict[str, WorldModel], held: Dataset, task, candidates: int,
                       observations: int, exact: str | None, seed: int) -> dict:
    """The lambda that calibrates each scorer where the filter uses it: per held-out row (s, a, s', o)
    whose s' does not end the episode, the candidates are the true s' and ``candidates - 1`` draws
    of ``model``'s f_T from (s, a) (the particles an SIR step proposes); :func:`_temperature` of
    each scorer's l over them. A proper score: were f_T and l exact, lambda = 1 would minimise it.
    ``exact`` names the scorer that is the exact likelihood (scored in float64; None: none)."""
    g = torch.Generator().manual_seed(seed)
    live = torch.nonzero(~task.is_terminal(held.next_states.double())).squeeze(1)
    if live.numel() == 0:
        raise ValueError(f"every one of the {len(held)} held-out rows ends its episode: no filter step to "
                         "calibrate l on; hold out more data")
    pick = live[torch.randperm(live.numel(), generator=g)[:observations]]
    M, B = pick.numel(), candidates
    s, a, s2, o = held.states[pick], held.actions[pick], held.next_states[pick], held.observations[pick]
    with unchecked(), torch.no_grad():
        drawn = model.sample_next_states(_repeat(s, B - 1).float(), _repeat(a, B - 1), generator=g)
    states = torch.cat([s2[:, None].float(), drawn.reshape(M, B - 1, -1).float()], dim=1).reshape(M * B, -1)
    out = {"candidates": B, "observations": M}
    for name, wm in scorers.items():
        dtype = torch.float64 if name == exact else torch.float32
        with unchecked(), torch.no_grad():
            l = wm.log_likelihood(states.to(dtype), _repeat(a, B), _repeat(o, B).reshape(M * B, *o.shape[1:]))
        out[name] = _temperature(l.reshape(M, B))
    return out


def likelihood_ranking(scorers: dict[str, WorldModel], held: Dataset, kinds: tuple[str, ...],
                       radii: tuple[float, ...], candidates: int, observations: int, exact: str | None,
                       seed: int) -> dict:
    """How each scorer ranks the true state among B candidates per held-out observation (see the
    module docstring); ``exact`` names the scorer that is the exact likelihood (None: there is none).

    Scorers' states are float32, the exact one's float64.
    """
    g = torch.Generator().manual_seed(seed)
    B = candidates
    pick = _pick(held, observations, g)
    M = pick.numel()
    if M < B:
        raise ValueError(f"the likelihood ranking needs at least B={B} held-out rows, got {M}; "
                         f"pass a smaller --candidates or hold out more data")
    s2, a, o = held.next_states[pick], held.actions[pick], held.observations[pick]
    S, obs_shape = s2.shape[1], tuple(o.shape[1:])
    # shuffled: the true state, then the next states of B - 1 other picked rows (rotations of the pick)
    shuffled = s2[(torch.arange(M)[:, None] + torch.arange(B)) % M]  # [M, B, S], column 0 = the true s'
    sets = {"shuffled": shuffled}
    for r in radii:
        near = nearby_states(s2.double(), kinds, r, B - 1, g).to(s2.dtype)
        sets[f"nearby_{r:g}"] = torch.cat([s2[:, None], near], dim=1)

    def score(wm: WorldModel, states: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
        with unchecked():
            return wm.log_likelihood(states.reshape(-1, S).to(dtype), _repeat(a, B),
                                     _repeat(o, B).reshape(-1, *obs_shape)).reshape(M, B)

    scores = {name: {k: score(wm, st, torch.float64 if name == exact else torch.float32) for k, st in sets.items()}
              for name, wm in scorers.items()}
    out = {"candidates": B, "observations": M, "radii": list(radii)}
    for k in sets:
        out[k] = {name: _ranking(scores[name][k]) for name in scorers}
    out["temperature"] = {k: {name: _temperature(scores[name][k]) for name in scorers} for k in sets}
    if exact is None:
        out["exact_comparisons"] = NO_EXACT
    else:
        for name in scorers:
            if name != exact:
                out[f"spearman_{name}_vs_exact"] = {k: float(_spearman(scores[name][k], scores[exact][k]).mean())
                                                    for k in sets}
                out[f"pearson_{name}_vs_exact"] = {k: float(_pearson(scores[name][k], scores[exact][k]).mean())
                                                   for k in sets if k != "shuffled"}
    out["about"] = {
        "shuffled / nearby_r": "scorer -> ranking of the true s' among B candidate states for one observation: "
                               "B - 1 next states of other held-out rows / B - 1 states at distance r (state units)",
        "top1": "share in [0, 1] of observations whose true state scores strictly highest",
        "temperature": "per candidate set and scorer, the lambda whose weights exp(l / lambda) give the true state "
                       "the highest mean log-probability among the candidates (the exact likelihood: ~1)",
        "auc": "chance in [0, 1] that the true state outscores one candidate (ties count 1/2; 0.5 = chance)",
        "exact": "the simulator's exact log-likelihood: what the ranking can reach with these candidates",
        "spearman / pearson": "mean over observations of the rank / linear correlation of l with the exact "
                              "log-likelihood over the observation's candidates (1 = the same order / shape)",
    }
    return out


def observation_moments(model: LearnedWorldModel, simulator: WorldModel, held: Dataset, conditions: int,
                        samples: int, ode_steps: int, seed: int) -> dict:
    """f_Z's conditional mean and noise per observation dimension against the simulator's, on
    ``conditions`` held-out (s', a) with ``samples`` = K draws each, for the distilled sampler and
    its diffusion teacher at ``ode_steps``.

    Per dimension: the median and 90th percentile over conditions of |mean_model - mean_sim|
    (each a K-sample mean; ``simulator_floor`` is the same median for two independent simulator
    means over sqrt(2), the part of the error that K samples leave), and the median over
    conditions of each sampler's per-condition standard deviation. Images: over the pixels in
    [0, 1], reported as the mean over pixels of each statistic.
    """
    g = torch.Generator().manual_seed(seed)
    pick = _pick(held, conditions, g)
    s2, a = held.next_states[pick], held.actions[pick]
    M, K = s2.shape[0], samples
    sr, ar = _repeat(s2, K), _repeat(a, K)

    def draw(wm: WorldModel, dtype) -> torch.Tensor:
        with unchecked():
            return _flat(wm.sample_observations(sr.to(dtype), ar, generator=g), model.image).reshape(M, K, -1).double()

    sim_a, sim_b = draw(simulator, torch.float64), draw(simulator, torch.float64)
    per_dim = (lambda v: v.tolist()) if not model.image else (lambda v: float(v.mean()))  # noqa: E731
    out = {"conditions": M, "samples_per_condition": K, "per_dimension": not model.image,
           "simulator_sd": per_dim(sim_a.std(dim=1).median(dim=0).values),
           "simulator_floor": per_dim((sim_a.mean(1) - sim_b.mean(1)).abs().median(dim=0).values / 2 ** 0.5)}
    for name, wm in (("distilled", model), (f"diffusion_{ode_steps}_steps", model.with_sampler("diffusion", ode_steps))):
        x = draw(wm, torch.float32)
        err = (x.mean(1) - sim_a.mean(1)).abs()
        out[name] = {"mean_error_median": per_dim(err.median(dim=0).values),
                     "mean_error_p90": per_dim(err.quantile(0.9, dim=0)),
                     "sd": per_dim(x.std(dim=1).median(dim=0).values)}
    out["about"] = {
        "mean_error_median / _p90": "median / 90th percentile over conditions of |model mean - simulator mean| per "
                                    "observation dimension (observation units; images: pixels in [0, 1])",
        "sd": "median over conditions of the per-condition standard deviation of the samples",
        "simulator_floor": "the mean error that K simulator samples alone leave (two simulator means, over sqrt 2)",
    }
    return out


COVERAGE_BINS = (0, 1, 3, 10)  # held training rows near a held move: none, 1-2, 3-9, 10 or more


def held_move_leak(model: WorldModel, simulator: WorldModel, sets, radius: float, samples: int, seed: int,
                   train: Dataset | None = None, coverage_radius: float | None = None) -> dict:
    """Per named set of held moves ``{name: (states [M, S], actions [M])}`` (``ProblemSpec.held_moves``):
    the share of ``samples`` f_T draws per move that end farther than ``radius`` from the state
    the world holds them at, beside the simulator's share.

    With ``train`` (the rows the model was fitted to), whether the leaks are the data's:
    ``in_sample``, f_T's leak on the training rows a wall held (``training.held_rows``); per set,
    ``nearest_neighbour``, the leak of the data read as a model (the share of held moves whose
    nearest training row with the same action, Euclidean in state units, moved farther than
    ``radius``), and ``by_coverage``, f_T's leak binned by the number of training rows within
    ``coverage_radius`` with the same action that a wall held (``COVERAGE_BINS``)."""
    if train is not None and coverage_radius is None:
        raise ValueError("held_move_leak with training rows needs coverage_radius (state units)")
    g = torch.Generator().manual_seed(seed)

    def shares(wm: WorldModel, states, actions, dtype) -> torch.Tensor:  # -> [M], the share of draws let through
        sr, ar = _repeat(states.double(), samples), _repeat(actions, samples)
        with unchecked():
            s2 = wm.sample_next_states(sr.to(dtype), ar, generator=g).double()
        return ((s2 - sr).norm(dim=1) > radius).double().view(-1, samples).mean(dim=1)

    out = {"radius": radius, "samples_per_move": samples}
    if train is not None:
        from voila.learning.training import held_rows

        s, a = train.states.double(), train.actions
        moved = (train.next_states.double() - s).norm(dim=1) > radius
        held = held_rows(train.next_states.double() - s, a, model.num_actions)
        out["coverage_radius"] = coverage_radius
        out["in_sample"] = {"rows": int(held.sum()),
                            "learned": float(shares(model, s[held], a[held], torch.float32).mean()) if held.any() else None}
    for name, (states, actions) in sets.items():
        learned = shares(model, states, actions, torch.float32)
        entry = {"moves": int(states.shape[0]), "learned": float(learned.mean()),
                 "simulator": float(shares(simulator, states, actions, torch.float64).mean())}
        if train is not None:
            entry.update(_coverage(states.double(), actions, s, a, moved, held, learned, coverage_radius))
        out[name] = entry
    out["about"] = ("set -> share in [0, 1] of next states farther than radius (state units) from the state a wall "
                    "holds; by_coverage: held moves binned by the training rows within coverage_radius, same "
                    "action, that a wall held")
    return out


def _coverage(states, actions, s, a, moved, held, learned, coverage_radius: float, chunk: int = 1024) -> dict:
    """``nearest_neighbour`` and ``by_coverage`` of :func:`held_move_leak` for one set of held
    moves ``states [M, S], actions [M]`` against training rows ``s [N, S], a [N]`` (``moved``,
    ``held [N]`` bool) and f_T's per-move leak ``learned [M]``; distances in chunks of moves."""
    nn_moved = torch.ones(states.shape[0], dtype=torch.bool)  # no row of the action: nothing says it is held
    near_held = torch.zeros(states.shape[0], dtype=torch.long)
    for act in actions.unique().tolist():
        rows = torch.nonzero(a == act).squeeze(1)
        if rows.numel() == 0:
            continue
        for mine in torch.nonzero(actions == act).squeeze(1).split(chunk):
            d = torch.cdist(states[mine], s[rows])
            nn_moved[mine] = moved[rows][d.argmin(dim=1)]
            near_held[mine] = ((d <= coverage_radius) & held[rows][None]).sum(dim=1)
    bins = {}
    for lo, hi in zip(COVERAGE_BINS, COVERAGE_BINS[1:] + (None,)):
        m = near_held >= lo if hi is None else (near_held >= lo) & (near_held < hi)
        label = f">= {lo}" if hi is None else (f"{lo}" if hi == lo + 1 else f"{lo}-{hi - 1}")
        bins[label] = {"moves": int(m.sum()), "learned": float(learned[m].mean()) if m.any() else None}
    return {"nearest_neighbour": float(nn_moved.double().mean()), "by_coverage": bins}


def reconstruction(model: LearnedWorldModel, held: Dataset, rows: int, seed: int) -> dict:
    """The image autoencoder on ``rows`` held-out images: mean squared pixel error (pixels in
    [0, 1]) of D(a, E(a, o)) against o, beside the error of the held-out mean image (what a
    latent that carried nothing would give)."""
    pick = _pick(held, rows, torch.Generator().manual_seed(seed))
    o, a = held.observations[pick], held.actions[pick]
    target = o.to(torch.float32) / 255
    with torch.inference_mode():
        decoded = model.autoencoder.decode(a, model.encode_observations(o, a))
    return {"images": int(pick.numel()), "mse": float(((decoded - target) ** 2).mean()),
            "mean_image_mse": float(((target.mean(0, keepdim=True) - target) ** 2).mean()),
            "about": "mean squared pixel error, pixels in [0, 1]: D(a, E(a, o)) against o, and the mean image against o"}


def transition_statistics(model: WorldModel, simulator: WorldModel, held: Dataset, statistics, rows: int,
                          samples: int, seed: int) -> dict:
    """The problem's named statistics of transitions (``ProblemSpec.transition_statistics``:
    ``(states [M, S], actions [M], next_states [M, S]) -> {name: float}``) of f_T and of the
    simulator from the same ``rows`` held-out (s, a), ``samples`` draws each."""
    g = torch.Generator().manual_seed(seed)
    pick = _pick(held, rows, g)
    s, a = _repeat(held.states[pick].double(), samples), _repeat(held.actions[pick], samples)
    with unchecked():
        learned = model.sample_next_states(s.float(), a, generator=g).double()
        sim = simulator.sample_next_states(s, a, generator=g)
    ours, theirs = statistics(s, a, learned), statistics(s, a, sim)
    return {"conditions": int(pick.numel()), "samples": samples,
            **{name: {"learned": float(value), "simulator": float(theirs[name])} for name, value in ours.items()}}


def terminal_agreement(model: WorldModel, problem: Problem, transitions: int, seed: int) -> dict:
    """Per evaluation split (walls the data may never have shown): ``transitions`` uniform-random
    moves in the split's simulator; of the moves the simulator ends in failure (terminal, no
    success: a collision), the share f_T lets through (its s' not terminal), and of the moves the
    simulator lets through, the share f_T ends. Each beside its floor: the same shares for a
    fresh draw of the simulator from the same (s, a), which a stochastic world does not keep at 0
    (a slip that stops short of the obstacle). A split whose world has other states than the
    model (hidden dimensions such as a reality world's box sizes) is skipped, with the reason."""
    from voila.learning.data import collect_problem
    from voila.problems import make

    out = {"transitions_per_split": transitions}
    for k, split in enumerate(problem.spec.eval_splits):
        world = make(problem.name, split=split)
        if world.simulator.state_dim != model.state_dim:  # a world with hidden state the model lacks
            out[split] = {"skipped": f"the split's world has {world.simulator.state_dim}-D states, the model "
                                     f"{model.state_dim}-D"}
            continue
        data = collect_problem(world, transitions, seed=seed + k, num_envs=min(256, transitions))
        task = world.task
        with unchecked():
            learned = model.sample_next_states(data.states, data.actions,
                                               generator=torch.Generator().manual_seed(seed + k))
        fresh = world.simulator.sample_next_states(data.states.double(), data.actions,
                                                   generator=torch.Generator().manual_seed(seed + k + 1))
        sim_end = task.is_terminal(data.next_states.double())
        failed = sim_end & ~task.is_success(data.next_states.double())
        free = ~sim_end
        learned_end, fresh_end = task.is_terminal(learned.double()), task.is_terminal(fresh)

        def share(ended, rows, value):
            return float((ended[rows] == value).double().mean()) if rows.any() else None

        out[split] = {"failures": int(failed.sum()), "free_moves": int(free.sum()),
                      "failures_let_through": share(learned_end, failed, False),
                      "failures_let_through_simulator": share(fresh_end, failed, False),
                      "free_moves_ended": share(learned_end, free, True),
                      "free_moves_ended_simulator": share(fresh_end, free, True)}
    out["about"] = ("split -> of the simulator's failed moves (terminal without success), the share f_T's s' is not "
                    "terminal (a wall walked through); of its free moves, the share f_T's s' is terminal; the "
                    "*_simulator shares: a fresh simulator draw from the same (s, a), the floor of a stochastic world")
    return out


def static_posterior(model: WorldModel, problem: Problem, transitions: int, seed: int, lam: float,
                     max_values: int = 16) -> dict | str:
    """Per evaluation split: how well l tells the world's static state dimensions (``state_kinds``
    "static": LeggedNavigation's wall configuration) from one observation, as the filter asks it.
    ``transitions`` random-policy moves in the split's simulator; each non-terminal s' is paired
    with every distinct value b_0 draws for its static dimensions (the true one among them), and
    each scored on the move's observation. Reported: the share of rows where the true value scores
    strictly highest, and the mean posterior mass on it, softmax over the values of l / ``lam``
    (the problem's learned lambda), beside the simulator's exact likelihood at 1 where it has one
    (values no observation tells apart tie there and share the mass: what one observation can tell;
    an l surer than that scores above it where it breaks the ties the right way).
    A string with the reason where the problem has no static dimensions or b_0 draws more than
    ``max_values`` distinct values."""
    from voila.learning.data import collect_problem
    from voila.problems import make

    static = [i for i, k in enumerate(problem.spec.state_kinds) if k == "static"]
    if not static:
        return f"{problem.name} has no static state dimensions"
    b0 = problem.task.sample_initial_states(1024, torch.Generator().manual_seed(seed))
    values = b0[:, static].unique(dim=0)
    if len(values) > max_values:
        return f"b_0 draws {len(values)} distinct values of the static dimensions (more than {max_values})"
    V = len(values)
    out = {"values": V, "lam": lam, "transitions_per_split": transitions}
    for k, split in enumerate(problem.spec.eval_splits):
        world = make(problem.name, split=split)
        if world.simulator.state_dim != model.state_dim:
            out[split] = {"skipped": f"the split's world has {world.simulator.state_dim}-D states, the model "
                                     f"{model.state_dim}-D"}
            continue
        data = collect_problem(world, transitions, seed=seed + k, num_envs=min(256, transitions))
        live = ~world.task.is_terminal(data.next_states.double())
        s, a, o = data.next_states[live], data.actions[live], data.observations[live]
        row = {"rows": int(live.sum())}
        if not row["rows"]:
            out[split] = row | {"skipped": "every move of the split ended the episode"}
            continue
        truth = (s[:, None, static] == values[None].to(s.dtype)).all(dim=2).to(torch.float64).argmax(dim=1)
        candidates = _repeat(s, V).clone()
        candidates[:, static] = values.to(s.dtype).repeat(len(s), 1)
        a_c, o_c = _repeat(a, V), _repeat(o, V)
        scorers = {"learned": (model, lam)}
        if has_exact_likelihood(world.simulator, data):
            scorers["exact"] = (world.simulator, 1.0)
        for name, (scorer, temperature) in scorers.items():
            with torch.inference_mode(), unchecked():
                cand = candidates.double() if name == "exact" else candidates
                scores = scorer.log_likelihood(cand, a_c, o_c).view(-1, V).double()
            true_score = scores.gather(1, truth[:, None]).squeeze(1)
            others = scores.scatter(1, truth[:, None], float("-inf")).amax(dim=1)
            mass = torch.softmax(scores / temperature, dim=1).gather(1, truth[:, None]).squeeze(1)
            row[name] = {"true_first": float((true_score > others).double().mean()),
                         "true_mass": float(mass.mean())}
        out[split] = row
    out["about"] = ("split -> over the split's random-policy s' (non-terminal), each scored under every value b_0 "
                    "draws for the static dimensions: the share where the true value scores strictly highest and "
                    "the mean posterior mass softmax(l / lam) on it; exact: the simulator's likelihood at 1, whose "
                    "ties (values no observation tells apart) share the mass: what one observation can tell")
    return out


def twin_ratios(scorer: WorldModel, simulator: WorldModel, held: Dataset, twin, observations: int, exact: bool,
                seed: int, draws: int = 64) -> dict[str, torch.Tensor | None]:
    """Per held-out pair (s', twin(s')) that no observation tells apart (see :func:`twin_calibration`):
    ``{"states", "twins" [P, S], "actions" [P], "one" [P]: l(s') - l(twin) on the pair's held-out
    observation, "expected" [P]: its mean over ``draws`` fresh simulator observations of s'}``
    (float64 ratios; None, not computed, where fewer than 2 pairs are left)."""
    g = torch.Generator().manual_seed(seed)
    pick = _pick(held, observations, g)
    s2, a, o = held.next_states[pick].double(), held.actions[pick], held.observations[pick]
    t = twin(s2)
    if exact:
        with unchecked():
            same = torch.ones(s2.shape[0], dtype=torch.bool)
            for _ in range(8):
                fresh = simulator.sample_observations(s2, a, generator=g)
                diff = simulator.log_likelihood(s2, a, fresh) - simulator.log_likelihood(t, a, fresh)
                same &= diff.abs() < 1e-6
        s2, t, a, o = s2[same], t[same], a[same], o[same]
    s2, t = s2.float(), t.float()
    if s2.shape[0] < 2:
        return {"states": s2, "twins": t, "actions": a, "one": None, "expected": None}
    with unchecked():
        one = (scorer.log_likelihood(s2, a, o) - scorer.log_likelihood(t, a, o)).double()
        expected = torch.zeros_like(one)
        for _ in range(draws):
            fresh = simulator.sample_observations(s2, a, generator=g)
            expected += (scorer.log_likelihood(s2, a, fresh) - scorer.log_likelihood(t, a, fresh)).double()
    return {"states": s2, "twins": t, "actions": a, "one": one, "expected": expected / draws}


def twin_calibration(scorer: WorldModel, simulator: WorldModel, held: Dataset, twin, observations: int,
                     exact: bool, seed: int, draws: int = 64) -> dict:
    """l(s', a, o) - l(twin(s'), a, o) for held-out (s', a, o), where ``twin`` (``ProblemSpec.observation_twin``)
    maps a state to one that no observation tells apart from it: it should be 0 (a spread is
    evidence the likelihood invents, and the filter accumulates it step after step). With an
    exact simulator likelihood, only pairs it scores equally on 8 fresh observations are kept.

    ``mean``, ``sd``: over the pairs, on each pair's held-out observation (the evidence of one
    filter step). ``expected_*``: the expected ratio E_o[l(s', a, o) - l(twin, a, o)] per pair,
    o ~ Z(s', a) estimated from ``draws`` fresh simulator observations, then its mean, sd, median
    and 90th percentile of its absolute value over the pairs (the bias that does not average out
    over steps; ``sd`` is this spread plus the observation noise's)."""
    r = twin_ratios(scorer, simulator, held, twin, observations, exact, seed, draws)
    if r["one"] is None:
        return {"pairs": int(r["states"].shape[0]), "note": "fewer than 2 twin pairs that no observation tells apart"}
    d, expected = r["one"], r["expected"]
    size = expected.abs()
    return {"pairs": int(d.shape[0]), "mean": float(d.mean()), "sd": float(d.std()), "draws": draws,
            "expected_mean": float(expected.mean()), "expected_sd": float(expected.std()),
            "expected_abs_median": float(size.median()), "expected_abs_p90": float(size.quantile(0.9)),
            "about": "l(s') - l(twin(s')) in nats per observation, over pairs no observation tells apart (ideal: 0, 0); "
                     "expected_*: its expectation over fresh observations of s', per pair"}


def fidelity_table(report: dict, obs_names: tuple[str, ...] = ()) -> str:
    """The fidelity measures of an :func:`assess` report as one Markdown table."""
    om, rows = report["observation_moments"], []
    teacher = next(k for k in om if k.startswith("diffusion_"))
    dims = len(om["simulator_sd"]) if om["per_dimension"] else 0
    names = obs_names if len(obs_names) == dims else tuple(str(i) for i in range(dims))

    def cells(v) -> str:
        return " / ".join(f"{x:.4g}" for x in v) if isinstance(v, list) else f"{v:.4g}"

    label = f" ({', '.join(names)})" if dims else " (mean over pixels)"
    rows.append(("f_Z", f"median abs. error of the mean{label}", cells(om["distilled"]["mean_error_median"]),
                 cells(om[teacher]["mean_error_median"]), cells(om["simulator_floor"]) + " (sampling floor)"))
    rows.append(("f_Z", f"p90 abs. error of the mean{label}", cells(om["distilled"]["mean_error_p90"]),
                 cells(om[teacher]["mean_error_p90"]), ""))
    rows.append(("f_Z", f"noise sd{label}", cells(om["distilled"]["sd"]), cells(om[teacher]["sd"]),
                 cells(om["simulator_sd"])))
    leak = report.get("held_move_leak")
    if isinstance(leak, dict):
        for name, v in leak.items():
            if isinstance(v, dict) and "moves" in v:
                rows.append(("f_T", f"held moves let through, {name} ({v['moves']} moves, > {leak['radius']:g})",
                             f"{v['learned']:.1%}", "", f"{v['simulator']:.1%}"))
    if isinstance(leak, dict) and "in_sample" in leak:
        if leak["in_sample"]["learned"] is not None:
            rows.append(("f_T", f"training rows a wall held, let through ({leak['in_sample']['rows']} rows, in sample)",
                         f"{leak['in_sample']['learned']:.1%}", "", "0.0%"))
        for name, v in leak.items():
            if isinstance(v, dict) and "by_coverage" in v:
                rows.append(("f_T", f"held moves let through, {name}, the data's nearest row (same action) as the model",
                             f"{v['nearest_neighbour']:.1%}", "", "0.0%"))
                bins = v["by_coverage"]
                rows.append(("f_T", f"held moves let through, {name}, by held training rows within "
                                    f"{leak['coverage_radius']:g}: {' / '.join(bins)}",
                             " / ".join("-" if b["learned"] is None else f"{b['learned']:.0%} ({b['moves']})"
                                        for b in bins.values()), "", "0.0%"))
    for split, v in report.get("terminal_agreement", {}).items():
        if isinstance(v, dict) and v.get("failures_let_through") is not None:
            rows.append(("f_T", f"failed moves (collisions) let through, {split} ({v['failures']} moves)",
                         f"{v['failures_let_through']:.1%}", "", f"{v['failures_let_through_simulator']:.1%}"))
    post = report.get("static_posterior")
    for split, v in (post.items() if isinstance(post, dict) else ()):
        if isinstance(v, dict) and "learned" in v:
            exact = v.get("exact")
            rows.append(("l", f"the true static dimensions (world) among b_0's {post['values']}, {split}: first, "
                              f"posterior mass at lambda {post['lam']:g} ({v['rows']} observations)",
                         f"{v['learned']['true_first']:.1%}, {v['learned']['true_mass']:.1%}", "",
                         "-" if exact is None else f"{exact['true_first']:.1%}, {exact['true_mass']:.1%}"))
    free = report["transition_support"].get("free_moves_within", {})
    for r, v in free.items():
        rows.append(("f_T", f"free moves within {r} of the simulator's", f"{v['learned']:.1%}", "", f"{v['simulator']:.1%}"))
    cal = report.get("twin_calibration")
    if isinstance(cal, dict) and "sd" in cal:
        rows.append(("l", f"l(s') - l(twin) over {cal['pairs']} pairs: mean, sd (nats)",
                     f"{cal['mean']:+.3f}, {cal['sd']:.3f}", "", "0, 0"))
        rows.append(("l", f"E_o[l(s') - l(twin)] per pair ({cal['draws']} observations each): mean, sd, "
                          "median and p90 of its size (nats)",
                     f"{cal['expected_mean']:+.3f}, {cal['expected_sd']:.3f}, {cal['expected_abs_median']:.3f}, "
                     f"{cal['expected_abs_p90']:.3f}", "", "0, 0, 0, 0"))

    def lam(t: dict | None) -> str:
        if not t or t["lam"] is None:
            return "-"
        edge = ("<= " if t["lam"] < 1 else ">= ") if t["at_grid_edge"] else ""
        return f"{edge}{t['lam']:.3g}"

    lik, ft = report.get("likelihood", {}), report.get("filter_temperature")
    if isinstance(ft, dict):
        rows.append(("l", f"lambda that calibrates l among the true s' and {ft['candidates'] - 1} f_T draws "
                          f"(the filter's particles; {ft['observations']} rows)",
                     lam(ft.get("learned_float32")), "", lam(ft.get("exact"))))
    for k, by in lik.get("temperature", {}).items():
        rows.append(("l", f"lambda that calibrates l among {lik['candidates']} candidates, {k.replace('_', ' ')}",
                     lam(by.get("learned_float32")), "", lam(by.get("exact"))))
    lines = [f"| component | measure | learned (distilled) | diffusion teacher, {teacher.split('_')[1]} steps | simulator |",
             "|---|---|---|---|---|"]
    return "\n".join(lines + [f"| {' | '.join(r)} |" for r in rows])


def assess(model: LearnedWorldModel, problem: Problem, held: Dataset, conditions: int = 200, samples: int = 64,
           steps: tuple[int, ...] = DEFAULT_STEPS, candidates: int = 64, observations: int = 2048, seed: int = 0,
           bf16_model: LearnedWorldModel | None = None, moment_conditions: int = 400, moment_samples: int = 256,
           moment_ode_steps: int = 25, terminal_transitions: int = 2000, train: Dataset | None = None) -> dict:
    """Everything ``voila assess`` reports (see the module docstring), against ``problem.simulator``
    with ``problem.spec``'s radii and state kinds; ``train`` (the rows the model was fitted to)
    adds the held moves' coverage by the data (:func:`held_move_leak`)."""
    t0 = time.perf_counter()
    spec, simulator = problem.spec, problem.simulator
    kinds, radii = tuple(spec.state_kinds), tuple(spec.assess_radii)
    if not radii:
        raise ValueError(f"{spec.name}: assess_radii is empty; give the ProblemSpec at least one radius (state units)")
    dtypes = {"float32": model} | ({"bfloat16": bf16_model} if bf16_model is not None else {})
    scorers = {f"learned_{name}": wm for name, wm in dtypes.items()}
    exact = None
    if has_exact_likelihood(simulator, held):
        exact = "exact"
        scorers["exact"] = simulator
    return {
        "problem": spec.name,
        "split": problem.split,
        "held_out_rows": len(held),
        "units": "distances in the problem's state (or observation) units; shares and AUCs in [0, 1]",
        "distance": "energy distance, Euclidean norm: 2E|X-Y| - E|X-X'| - E|Y-Y'| (U-statistics), mean over conditions",
        "transition": sampler_distances(model, simulator, held, "transition", conditions, samples, steps, dtypes, seed),
        "observation": sampler_distances(model, simulator, held, "observation", conditions, samples, steps, dtypes,
                                         seed + 7),
        "transition_support": transition_support(model, simulator, held, kinds, radii, conditions, samples, seed + 11,
                                                 spec.action_names),
        "likelihood": likelihood_ranking(scorers, held, kinds, radii, candidates, observations, exact, seed + 1),
        "filter_temperature": filter_temperature(model, scorers, held, problem.task, candidates, observations, exact,
                                                 seed + 23),
        "observation_moments": observation_moments(model, simulator, held, moment_conditions, moment_samples,
                                                   moment_ode_steps, seed + 13),
        "held_move_leak": (held_move_leak(model, simulator, spec.held_moves(simulator), min(radii), 8, seed + 17,
                                          train=train, coverage_radius=max(radii))
                           if spec.held_moves else f"{spec.name} declares no held moves (ProblemSpec.held_moves)"),
        "twin_calibration": (twin_calibration(model, simulator, held, spec.observation_twin, observations,
                                              exact is not None, seed + 19)
                             if spec.observation_twin else
                             f"{spec.name} declares no observation twins (ProblemSpec.observation_twin)"),
        "reconstruction": (reconstruction(model, held, observations, seed + 23) if model.image
                           else "vector observations: no autoencoder"),
        "transition_statistics": (transition_statistics(model, simulator, held, spec.transition_statistics,
                                                        conditions, samples, seed + 29)
                                  if spec.transition_statistics else
                                  f"{spec.name} declares no transition statistics (ProblemSpec.transition_statistics)"),
        "terminal_agreement": terminal_agreement(model, problem, terminal_transitions, seed + 31),
        "static_posterior": static_posterior(model, problem, terminal_transitions, seed + 37, spec.learned_lam),
        "assess_time_s": round(time.perf_counter() - t0, 3),
    }
