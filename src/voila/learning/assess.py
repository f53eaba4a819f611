"""``voila assess``: the learned samplers and likelihood against the simulator, on held-out data.

Two-sample distance: the energy distance (Szekely & Rizzo) with the Euclidean norm,
``D(P, Q) = 2 E||X - Y|| - E||X - X'|| - E||Y - Y'||`` (U-statistics for the within-set terms,
so it is unbiased and can dip slightly below 0 when P = Q). It is computed per held-out
condition (s, a) (or (s', a) for observations) between K samples of the simulator and K of the
model, and averaged over conditions; the simulator against an independent simulator sample
gives the floor (0 for deterministic transitions). Units: those of the state / observation
(images: pixels in [0, 1], flattened).

Blocked moves: the held-out rows where the world did not move although the action moves the
state elsewhere in the data (an action whose median displacement is > 0), i.e. moves that a
wall or a border blocked; the share of the distilled f_T's samples there that move by more than
half that action's median displacement. A model that lets blocked moves through can walk a
robot's belief through a wall the robot stays stuck behind.

Likelihood: top-1 accuracy of l at ranking the true observation first among B candidates
(the observations of B - 1 other held-out rows), and the true state first among B candidate
states (what a particle filter needs), beside the exact model's; the same with hard, local
candidates (states perturbed by N(0, r^2) and their simulated observations); and the rank
(Spearman) and linear (Pearson) correlation between l and the exact log-likelihood over
candidate states for each held-out observation.
"""

from __future__ import annotations

import math
import time

import torch

from voila.learning.data import Dataset
from voila.learning.world_model import LearnedWorldModel
from voila.pomdp import WorldModel, unchecked

DEFAULT_STEPS = (1, 2, 5, 10, 25, 50, 100)


def energy_distance(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Per-condition energy distance between sample sets ``x [M, K, D]`` and ``y [M, K', D]``: ``-> [M]``."""
    x, y = x.to(torch.float64), y.to(torch.float64)
    k, k2 = x.shape[1], y.shape[1]
    dxy = torch.cdist(x, y).mean(dim=(1, 2))
    dxx = torch.cdist(x, x).sum(dim=(1, 2)) / (k * (k - 1))
    dyy = torch.cdist(y, y).sum(dim=(1, 2)) / (k2 * (k2 - 1))
    return 2 * dxy - dxx - dyy


def _repeat(x: torch.Tensor, k: int) -> torch.Tensor:
    return x.repeat_interleave(k, dim=0)


def _flat(o: torch.Tensor, image: bool) -> torch.Tensor:
    o = o.reshape(o.shape[0], -1)
    return o.to(torch.float32) / 255.0 if image else o.to(torch.float32)


def _spearman(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Row-wise Spearman correlation of ``[M, B]`` matrices (ties broken by order)."""
    ra = a.argsort(dim=1).argsort(dim=1).to(torch.float64)
    rb = b.argsort(dim=1).argsort(dim=1).to(torch.float64)
    return _pearson(ra, rb)


def _pearson(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    a = a.to(torch.float64) - a.to(torch.float64).mean(dim=1, keepdim=True)
    b = b.to(torch.float64) - b.to(torch.float64).mean(dim=1, keepdim=True)
    return (a * b).sum(1) / (a.norm(dim=1) * b.norm(dim=1)).clamp_min(1e-300)


def sampler_distances(model: LearnedWorldModel, true: WorldModel, held: Dataset, kind: str, conditions: int,
                      samples: int, steps: tuple[int, ...], dtypes: dict[str, LearnedWorldModel], seed: int) -> dict:
    """Energy distances of one sampler ("transition" or "observation") at each ODE step count."""
    g = torch.Generator().manual_seed(seed)
    pick = torch.randperm(len(held), generator=g)[:conditions]
    c = held.states[pick] if kind == "transition" else held.next_states[pick]
    a = held.actions[pick]
    M, K = c.shape[0], samples
    cr, ar = _repeat(c, K), _repeat(a, K)

    def draw(wm: WorldModel, dtype=torch.float32) -> tuple[torch.Tensor, float]:
        t0 = time.perf_counter()
        with unchecked():
            if kind == "transition":
                out = wm.sample_next_states(cr.to(dtype), ar, generator=g)
            else:
                out = wm.sample_observations(cr.to(dtype), ar, generator=g)
        return _flat(out, model.image).reshape(M, K, -1), time.perf_counter() - t0

    sim_a, _ = draw(true, torch.float64)
    sim_b, _ = draw(true, torch.float64)
    result = {"conditions": M, "samples_per_condition": K,
              "simulator_floor": float(energy_distance(sim_a, sim_b).mean())}
    for name, wm in dtypes.items():
        result[f"distilled_{name}"] = float(energy_distance(draw(wm)[0], sim_a).mean())
    diff = {}
    for n in steps:
        x, t = draw(model.with_sampler("diffusion", n))
        diff[str(n)] = float(energy_distance(x, sim_a).mean())
    result["diffusion_by_ode_steps"] = diff
    best = min(diff.values())
    # the fewest ODE steps whose distance is within 10% (or the floor's noise) of the best step count
    tol = max(0.1 * abs(best), 2 * abs(result["simulator_floor"]), 1e-12)
    result["ode_steps_needed"] = int(min(int(n) for n, v in diff.items() if v <= best + tol))
    result["diffusion_at_needed_steps"] = diff[str(result["ode_steps_needed"])]
    result["distilled_over_diffusion"] = result["distilled_float32"] / max(result["diffusion_at_needed_steps"], 1e-12)
    result["distilled_over_best_diffusion"] = result["distilled_float32"] / max(best, 1e-12)
    return result


def blocked_moves(model: WorldModel, held: Dataset, samples: int, seed: int) -> dict:
    """The share of ``model``'s transition samples that move where the world was blocked (see the
    module docstring): ``{"rows", "samples_per_row", "leak", "leak_by_action"}``; ``leak`` is NaN
    without blocked rows."""
    g = torch.Generator().manual_seed(seed)
    s, a = held.states.double(), held.actions
    displacement = (held.next_states.double() - s).norm(dim=1)
    num_actions = model.num_actions
    typical = torch.stack([displacement[a == k].median() if bool((a == k).any()) else displacement.new_zeros(())
                           for k in range(num_actions)])
    blocked = (displacement == 0) & (typical.index_select(0, a) > 0)
    rows = torch.nonzero(blocked).squeeze(1)
    result = {"rows": int(rows.numel()), "samples_per_row": samples, "leak": math.nan, "leak_by_action": {}}
    if rows.numel() == 0:
        return result
    c, ar = _repeat(s[rows], samples), _repeat(a[rows], samples)
    with unchecked():
        moved = (model.sample_next_states(c.to(torch.float32), ar, generator=g).double() - c).norm(dim=1)
    leaks = (moved > 0.5 * typical.index_select(0, ar)).double()
    result["leak"] = float(leaks.mean())
    result["leak_by_action"] = {str(k): float(leaks[ar == k].mean()) for k in range(num_actions) if bool((ar == k).any())}
    return result


def likelihood_quality(model: LearnedWorldModel, true: WorldModel, held: Dataset, candidates: int, groups: int,
                       local_radius: float, seed: int) -> dict:
    """Top-1 of l vs the exact likelihood (random and local candidates) and correlation with it."""
    g = torch.Generator().manual_seed(seed + 1)
    B, G = candidates, groups
    pick = torch.randperm(len(held), generator=g)[: G * B]
    G = pick.numel() // B
    pick = pick[: G * B].reshape(G, B)
    s2, a, o = held.next_states[pick], held.actions[pick], held.observations[pick]  # [G, B, ...]
    S = s2.shape[-1]
    obs_shape = tuple(o.shape[2:])

    def scores(wm: WorldModel, s_: torch.Tensor, a_: torch.Tensor, o_: torch.Tensor) -> torch.Tensor:
        with unchecked():
            return wm.log_likelihood(s_.reshape(-1, S), a_.reshape(-1), o_.reshape(-1, *obs_shape)).reshape(s_.shape[:-1])

    def pairs(wm):
        # L[g, i, j] = l(s'_gi, a_gi, o_gj)
        si = s2[:, :, None].expand(G, B, B, S)
        ai = a[:, :, None].expand(G, B, B)
        oj = o[:, None].expand(G, B, B, *obs_shape)
        return scores(wm, si.to(torch.float64 if wm is true else torch.float32), ai, oj)

    out = {"candidates": B, "groups": G}
    for name, wm in (("learned", model), ("exact", true)):
        L = pairs(wm)
        eye = torch.arange(B)
        out[f"top1_observation_{name}"] = float((L.argmax(dim=2) == eye).double().mean())  # true o among B obs
        out[f"top1_state_{name}"] = float((L.argmax(dim=1) == eye).double().mean())  # true s' among B states
    # local (hard) candidates: B - 1 states near the true one, their simulated observations
    GL = min(len(held), 8 * G)
    lp = torch.randperm(len(held), generator=g)[:GL]
    s_true, a_true, o_true = held.next_states[lp], held.actions[lp], held.observations[lp]
    noise = local_radius * torch.randn(GL, B, S, generator=g)
    noise[:, 0] = 0
    s_loc = s_true[:, None] + noise
    a_loc = a_true[:, None].expand(GL, B)
    with unchecked():
        o_loc = true.sample_observations(s_loc.reshape(-1, S).double(), a_loc.reshape(-1), generator=g)
    o_loc = o_loc.to(o.dtype).reshape(GL, B, *obs_shape)
    o_loc[:, 0] = o_true
    for name, wm in (("learned", model), ("exact", true)):
        s_f = s_loc.to(torch.float64 if wm is true else torch.float32)
        by_state = scores(wm, s_f, a_loc, o_true[:, None].expand(GL, B, *obs_shape))  # l(s_loc_j, a, o_true)
        by_obs = scores(wm, s_f[:, :1].expand(GL, B, S), a_loc, o_loc)  # l(s_true, a, o_loc_j)
        out[f"local_top1_state_{name}"] = float((by_state.argmax(dim=1) == 0).double().mean())
        out[f"local_top1_observation_{name}"] = float((by_obs.argmax(dim=1) == 0).double().mean())
        if name == "learned":
            learned_local = by_state
        else:
            exact_local = by_state
    out["local_groups"] = GL
    out["local_radius"] = local_radius
    # correlation with the exact log-likelihood over candidate states for one observation
    learned_rand = pairs(model).transpose(1, 2)  # [G, j=obs, i=state] -> per observation, over states
    exact_rand = pairs(true).transpose(1, 2)
    out["spearman_random_states"] = float(_spearman(learned_rand.reshape(-1, B), exact_rand.reshape(-1, B)).mean())
    out["spearman_local_states"] = float(_spearman(learned_local, exact_local).mean())
    out["pearson_local_states"] = float(_pearson(learned_local, exact_local).mean())
    return out


def assess(model: LearnedWorldModel, true: WorldModel, held: Dataset, conditions: int = 200, samples: int = 64,
           steps: tuple[int, ...] = DEFAULT_STEPS, candidates: int = 64, groups: int = 32,
           local_radius: float = 0.05, seed: int = 0, bf16_model: LearnedWorldModel | None = None) -> dict:
    """Everything ``voila assess`` reports (see the module docstring)."""
    t0 = time.perf_counter()
    dtypes = {"float32": model}
    if bf16_model is not None:
        dtypes["bfloat16"] = bf16_model
    report = {
        "distance": "energy distance, Euclidean norm: 2E|X-Y| - E|X-X'| - E|Y-Y'| (U-statistics), mean over conditions",
        "transition": sampler_distances(model, true, held, "transition", conditions, samples, steps, dtypes, seed),
        "observation": sampler_distances(model, true, held, "observation", conditions, samples, steps, dtypes, seed + 7),
        "likelihood": likelihood_quality(model, true, held, candidates, groups, local_radius, seed),
        "blocked_moves": blocked_moves(model, held, samples, seed + 11),
    }
    if bf16_model is not None:
        report["likelihood_bfloat16"] = likelihood_quality(bf16_model, true, held, candidates, groups, local_radius, seed)
    report["assess_time_s"] = round(time.perf_counter() - t0, 3)
    report["held_out_rows"] = len(held)
    report["note_nan"] = bool(any(isinstance(v, float) and math.isnan(v) for v in report["transition"].values()))
    return report
