"""``voila train``: every component of the learned world model, in order, resumable.

Order: transition diffusion (v_T) -> ODE targets -> f_T; [image problems: autoencoder E, D,
frozen]; [observation mean mu, frozen]; observation diffusion (v_Z, on o or z, minus mu where
there is one) -> ODE targets -> f_Z; likelihood l.
A finished component is skipped on a rerun; an interrupted one resumes from its last
checkpoint (see ``trainer.py``); ODE targets are cached in ``checkpoints/``. Training runs on one
device (CPU or CUDA): the data, the modules, every batch and every noise draw live there.
The dataset header says what the model is: ``state_kinds`` (missing: all continuous; f_T
predicts the non-static dimensions, see ``world_model.StateLayout``) and ``obs_dtype``
(``"uint8"``: images ``[C, H, W]``, modelled through the autoencoder's latent).
"""

from __future__ import annotations

import time
from pathlib import Path

import torch
from tqdm import tqdm

from voila.belief import wrap_angle
from voila.learning.config import TrainConfig
from voila.learning.data import Dataset
from voila.learning.distill import ode_targets
from voila.learning.io import read_json, read_tensors, write_json, write_tensors
from voila.learning.likelihood import grouped_batch, info_nce, neighbour_table
from voila.learning.trainer import component_done, fit, load_component
from voila.learning.world_model import (MODEL_FORMAT, MODEL_VERSION, StateLayout, build_components, is_image,
                                       model_observation_view, model_state_kinds)


def training_device(device: str | torch.device) -> torch.device:
    """``device`` ("cpu", "cuda", "cuda:N") as a torch device, checked to be usable on this machine."""
    try:
        dev = torch.device(device)
    except RuntimeError:
        raise ValueError(f"unknown device {str(device)!r}; use cpu, cuda or cuda:N") from None
    if dev.type not in ("cpu", "cuda"):
        raise ValueError(f"training runs on cpu or cuda, not {dev.type!r}; use cpu, cuda or cuda:N")
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {str(device)!r} is not available: this torch ({torch.__version__}) sees no CUDA GPU; "
                         "train with --device cpu, or install a CUDA build of torch on a machine with a GPU")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise ValueError(f"device {str(device)!r} does not exist: this machine has {torch.cuda.device_count()} "
                         "CUDA device(s); use --device cuda:0 .. cuda:N-1")
    return dev


HELDOUT_ROWS = 1024  # held-out rows of the logged held-out losses


def model_meta(data: Dataset, cfg: TrainConfig, data_dir: str | None) -> dict:
    """``model.json``: what the model is (from the dataset header) and how it was trained."""
    h = data.header
    meta = {
        "format": MODEL_FORMAT,
        "version": MODEL_VERSION,
        "problem": h["problem"],
        "state_dim": data.state_dim,
        "state_kinds": list(h.get("state_kinds") or ["continuous"] * data.state_dim),
        "observation_view": h.get("observation_view"),
        "observed_dims": h.get("observed_dims"),  # datasets written before views: read as a selection view
        "obs_shape": list(data.obs_shape),
        "obs_dtype": h["obs_dtype"],
        "num_actions": data.num_actions,
        "train_config": cfg.to_dict(),
        "dataset_header": h,
        "dataset_dir": str(Path(data_dir).resolve()) if data_dir else None,
    }
    meta["parameterisation"] = {
        "transition": "s' = s + f_T(s, a, omega_T) on the non-static dims; static copied, angles wrapped, "
                      "categorical rounded",
        "observation": ("o = D(a, z), z = {}" if is_image(meta) else "o = {}").format(
            "mu(s', a) + f_Z(s', a, omega_Z)" if cfg.observation_mean is not None else "f_Z(s', a, omega_Z)")}
    return meta


def held_rows(delta: torch.Tensor, a: torch.Tensor, num_actions: int) -> torch.Tensor:
    """Rows where a wall (or anything) held the state: ``delta [N, X]`` is zero while the action
    moves the state in most of its rows (so STAY's rows are not held ones): ``-> [N]`` bool."""
    still = (delta == 0).all(dim=1)
    still_share = torch.zeros(num_actions, device=a.device).index_add_(0, a, still.float())
    still_share /= torch.bincount(a, minlength=num_actions).clamp_min(1)
    return still & (still_share[a] < 0.5)


def boosted_rows(rare: torch.Tensor, boost: float) -> torch.Tensor:
    """Row indices in which each ``rare [N]`` row appears ``round(boost)`` times and every other
    row once (so a uniform draw over them draws rare rows ``boost`` times as often): ``-> [N']``."""
    every = torch.arange(rare.numel(), device=rare.device)
    extra = int(round(boost)) - 1
    if extra < 0:
        raise ValueError(f"transition_held_boost must be >= 1, got {boost}")
    return torch.cat([every, every[rare].repeat(extra)]) if extra else every


def jittered_conditions(c: torch.Tensor, k: int, jitter: float, std: torch.Tensor, kinds: tuple[str, ...] | None,
                        generator: torch.Generator) -> torch.Tensor:
    """``c [M, C]`` repeated k times, copies 2..k moved by ``N(0, (jitter std_d)^2)`` on the
    ``continuous`` and ``angle`` dims d (angles wrapped; ``kinds`` None: no dim moves): ``-> [k M, C]``."""
    c_rep = c.repeat(k, 1)
    if jitter > 0 and kinds is not None and k > 1:
        moved = torch.tensor([kind in ("continuous", "angle") for kind in kinds], device=c.device)
        noise = torch.randn(c_rep.shape[0] - c.shape[0], c.shape[1], generator=generator, device=c.device)
        c_rep[c.shape[0]:] += noise * (jitter * std.to(c.device) * moved)
        angles = [d for d, kind in enumerate(kinds) if kind == "angle"]
        if angles:
            c_rep[c.shape[0]:, angles] = wrap_angle(c_rep[c.shape[0]:, angles])
    return c_rep


def _distill_targets(directory: Path, name: str, teacher, c, a, cfg: TrainConfig, seed: int,
                     kinds: tuple[str, ...] | None = None):
    """ODE targets ``(c_rep, a_rep, omega, x_hat_n)`` on c's device, cached in
    ``checkpoints/NAME.targets.safetensors`` and reused only for the same teacher weights (their
    sha256), ODE steps, rows and jitter. ``kinds``: the state kinds of c's dims, where
    ``cfg.transition_distill_jitter`` moves the conditions (None: targets at the rows)."""
    path = directory / "checkpoints" / f"{name}.targets.safetensors"
    k = cfg.distill_targets_per_row
    jitter = cfg.transition_distill_jitter if kinds is not None else 0.0
    g = torch.Generator(device=c.device).manual_seed(seed + 17)
    c_rep, a_rep = jittered_conditions(c, k, jitter, teacher.cond_norm.std, kinds, g), a.repeat(k)
    teacher_name = name.replace("_distilled", "_diffusion")
    teacher_sha = read_json(directory / f"{teacher_name}.json").get("sha256")
    if path.is_file():
        t, info = read_tensors(path, device=c.device)
        if (info.get("ode_steps") == cfg.distill_ode_steps and t["omega"].shape[0] == c_rep.shape[0]
                and info.get("teacher_sha256") == teacher_sha and float(info.get("jitter", 0.0)) == jitter):
            return c_rep, a_rep, t["omega"], t["x_hat"], float(info["time_s"])
    t0 = time.perf_counter()
    with tqdm(total=c_rep.shape[0], desc=f"{name} ODE targets ({cfg.distill_ode_steps} steps)",
              dynamic_ncols=True, mininterval=1.0) as bar:
        omega, x_hat = ode_targets(teacher.eval(), c_rep, a_rep, cfg.distill_ode_steps, g,
                                   cfg.distill_target_batch, progress=bar)
    elapsed = time.perf_counter() - t0
    write_tensors(path, {"omega": omega, "x_hat": x_hat},
                  {"ode_steps": cfg.distill_ode_steps, "time_s": elapsed, "teacher_sha256": teacher_sha,
                   "jitter": jitter})
    return c_rep, a_rep, omega, x_hat, elapsed


def train_world_model(data: Dataset, directory: str | Path, cfg: TrainConfig, data_dir: str | None = None,
                      device: str | torch.device = "cpu") -> dict:
    """Train (or resume) every component into ``directory`` on ``device``; returns the timing summary.

    ``data`` is the whole dataset; ``cfg.holdout_fraction`` of its episodes are held out (the
    split is reproducible from ``cfg.seed``) and never trained on. Weights are initialised on
    the CPU from ``cfg.seed`` and then moved, so a CPU run does what it always did.
    """
    device = training_device(device)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    meta = model_meta(data, cfg, data_dir)
    if (directory / "model.json").is_file():
        old = read_json(directory / "model.json")
        same_data = {k: v for k, v in (old.get("dataset_header") or {}).items() if k != "collection_time_s"} == {
            k: v for k, v in meta["dataset_header"].items() if k != "collection_time_s"}
        try:  # compare through TrainConfig so that fields added later (with defaults) match
            same_cfg = TrainConfig.from_dict(old.get("train_config") or {}).to_dict() == meta["train_config"]
        except TypeError:
            same_cfg = False
        if not same_cfg or not same_data:
            raise ValueError(f"{directory} holds a model trained with another config or dataset; "
                             "use a new --out directory (or delete this one)")
    else:
        write_json(directory / "model.json", meta)
    train, held = data.split(cfg.holdout_fraction, cfg.seed)
    torch.manual_seed(cfg.seed)
    comps = {name: module.to(device) for name, module in build_components(meta, cfg).items()}
    times: dict[str, float] = {}
    common = {"directory": directory, "seed": cfg.seed, "checkpoint_every_s": cfg.checkpoint_every_s,
              "log_every": cfg.log_every}

    def run(name, module, loss_fn, num_rows, ccfg, params=None, extra_meta=None, heldout=None):
        if component_done(directory, name):
            info = load_component(directory, name, module)
            times[name] = float(info.get("training", {}).get("train_time_s", 0.0))
            if "targets_time_s" in info:
                times[name + "_targets"] = float(info["targets_time_s"])
            print(f"{name}: already trained ({times[name]:.1f} s), skipped")
            module.eval()
            return
        meta = {"module": module.config(), **(extra_meta or {})}
        summary = fit(name, module, loss_fn, num_rows, ccfg, meta=meta, params=params, heldout=heldout, **common)
        times[name] = summary["train_time_s"]
        if extra_meta and "targets_time_s" in extra_meta:
            times[name + "_targets"] = extra_meta["targets_time_s"]

    s, a, s2 = (x.to(device) for x in (train.states, train.actions, train.next_states))
    N = len(train)
    # held-out rows for the logged held-out losses (none when the split holds no episode)
    H = min(len(held), HELDOUT_ROWS)
    hs, ha, hs2 = (x[:H].to(device) for x in (held.states, held.actions, held.next_states))
    with_heldout = (lambda loss: loss) if H else (lambda loss: None)  # noqa: E731

    # --- transitions: x = delta = s' - s on the non-static dims (angles wrapped), c = s ------
    layout = StateLayout(model_state_kinds(meta))
    delta, hdelta = layout.delta(s, s2), layout.delta(hs, hs2)
    td = comps["transition_diffusion"]
    if not component_done(directory, "transition_diffusion"):
        td.fit_normalizers(s, delta)
    rows = boosted_rows(held_rows(delta, a, data.num_actions), cfg.transition_held_boost)  # [N'] into the rows
    run("transition_diffusion", td, lambda i, g: td.loss(s[rows[i]], a[rows[i]], delta[rows[i]], g), rows.numel(),
        cfg.transition_diffusion, heldout=with_heldout(lambda g: td.loss(hs, ha, hdelta, g)))
    _distill(directory, "transition_distilled", td, comps["transition_distilled"], s[rows], a[rows], cfg, run,
             kinds=layout.kinds)

    # --- observations: x = o (flattened) or z = E(a, o), condition c = V s' (the view) --------
    view = model_observation_view(meta)
    os2, ohs2 = (s2, hs2) if view is None else (s2.to(torch.float32) @ view.to(device).T,
                                                 hs2.to(torch.float32) @ view.to(device).T)
    if is_image(meta):
        ae = comps["autoencoder"]
        o_img, ho_img = train.observations.to(device), held.observations[:H].to(device)
        run("autoencoder", ae, lambda i, g: ae.loss(a[i], o_img[i]), N, cfg.autoencoder,
            heldout=with_heldout(lambda g: ae.loss(ha, ho_img)))
        ae.requires_grad_(False).eval()
        with torch.no_grad():
            x_obs = torch.cat([ae.encode(a[i:i + 4096], o_img[i:i + 4096]) for i in range(0, N, 4096)])
            hx_obs = ae.encode(ha, ho_img)
    else:
        x_obs = train.observations.reshape(N, -1).to(device, torch.float32)
        hx_obs = held.observations[:H].reshape(H, -1).to(device, torch.float32)
    x_target, hx_target = x_obs, hx_obs  # what v_Z and f_Z model: x, or x - mu(s', a)
    if "observation_mean" in comps:
        mean = comps["observation_mean"]
        if not component_done(directory, "observation_mean"):
            mean.fit_normalizers(os2, x_obs)
        run("observation_mean", mean, lambda i, g: mean.loss(os2[i], a[i], x_obs[i], cfg.observation_mean_loss), N,
            cfg.observation_mean, heldout=with_heldout(lambda g: mean.loss(ohs2, ha, hx_obs, cfg.observation_mean_loss)))
        mean.requires_grad_(False).eval()
        x_target = x_obs - mean.in_chunks(os2, a)
        hx_target = hx_obs - mean.in_chunks(ohs2, ha) if H else hx_obs
    od = comps["observation_diffusion"]
    if not component_done(directory, "observation_diffusion"):
        # a residual is the noise plus mu's rare large misses (next to walls): scaled by its core's spread
        od.fit_normalizers(os2, x_target, robust_x="observation_mean" in comps)
    run("observation_diffusion", od, lambda i, g: od.loss(os2[i], a[i], x_target[i], g), N, cfg.observation_diffusion,
        heldout=with_heldout(lambda g: od.loss(ohs2, ha, hx_target, g)))
    _distill(directory, "observation_distilled", od, comps["observation_distilled"], os2, a, cfg, run)

    # --- likelihood l(s', a, o): InfoNCE over B x B pairs ----------------------------------
    lik = comps["likelihood"]
    comps["observation_distilled"].requires_grad_(False).eval()
    if not component_done(directory, "likelihood"):
        lik.state_norm.fit(os2)
        lik.obs_norm.fit(x_obs)
        if lik.residual:
            lik.fit_residual_scale(os2, a, x_obs)
    params = list(lik.net.parameters()) + ([lik.quad] if lik.residual else [])
    nbrs = None
    if cfg.likelihood_group > 1 and not component_done(directory, "likelihood"):
        nbrs = neighbour_table(lik.state_norm(os2), cfg.likelihood_neighbours)

    def lik_loss(i, g):
        i = grouped_batch(i, nbrs, cfg.likelihood_group, g) if nbrs is not None else i
        return info_nce(lik.pair_logits(os2[i], a[i], x_obs[i]), cfg.likelihood_directions)

    B = min(cfg.likelihood.batch_size, H)  # held-out InfoNCE over B x B pairs of ungrouped held-out rows
    run("likelihood", lik, lik_loss, N, cfg.likelihood, params=params,
        heldout=with_heldout(lambda g: info_nce(lik.pair_logits(ohs2[:B], ha[:B], hx_obs[:B]),
                                                cfg.likelihood_directions)))

    summary = {"profile": cfg.profile, "components_s": times, "total_train_time_s": round(sum(times.values()), 3),
               "num_train_rows": N, "device": str(device), "torch_threads": torch.get_num_threads()}
    write_json(directory / "training_summary.json", summary)
    return summary


def _distill(directory, name, teacher, student, c, a, cfg, run, kinds=None):
    """Targets from the teacher's ODE sampler, then fit the one-step student (L_dist); ``kinds``:
    c's state kinds, for the transitions' jitter."""
    target_time = 0.0
    if not component_done(directory, name):
        student.copy_normalizers(teacher)
        c_rep, a_rep, omega, x_hat, target_time = _distill_targets(directory, name, teacher, c, a, cfg, cfg.seed,
                                                                   kinds)
        c_n = teacher.cond_norm(c_rep)
        loss_fn = lambda i, g: ((student.forward_normalized(c_n[i], a_rep[i], omega[i]) - x_hat[i]) ** 2).mean()  # noqa: E731
        num_rows = c_rep.shape[0]
    else:
        loss_fn, num_rows = None, 0
    ccfg = cfg.transition_distilled if name == "transition_distilled" else cfg.observation_distilled
    run(name, student, loss_fn, num_rows, ccfg,
        extra_meta={"targets_time_s": round(target_time, 3), "ode_steps": cfg.distill_ode_steps})
