"""Retrain a model's observation side (mu, the observation teacher, f_Z, l) with a config override,
keeping its transition samplers: an ablation of the observation side in minutes, not a full training.

    python benchmarks/retrain_observation_side.py MODEL_DIR OUT_DIR --data DATA_DIR \\
        --override '{"observation_mean": {"ema": 0.999}, "observation_mean_loss": "l1"}'

``voila train`` with the same ``--override`` on the same data trains the same observation side, bit
for bit (each component draws from its own seeded generator; with no override this script
reproduces the shipped FloorPositioning model's observation side exactly). OUT_DIR gets MODEL_DIR's
f_T; where MODEL_DIR has no transition teacher (a shipped model keeps the planning components only)
OUT_DIR's is an untrained placeholder, marked ``"placeholder": true`` in its JSON: ``voila assess``'s
transition-diffusion figures of OUT_DIR are then meaningless, everything else holds.
"""

import argparse
import json
import shutil
from pathlib import Path

import torch

from voila.learning.config import TrainConfig
from voila.learning.data import load_dataset
from voila.learning.io import read_json
from voila.learning.trainer import component_done, save_component
from voila.learning.training import model_meta, train_world_model
from voila.learning.world_model import build_components


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model", help="the model whose transition samplers are kept")
    ap.add_argument("out", help="a new model directory")
    ap.add_argument("--data", required=True, help="the dataset MODEL was trained on")
    ap.add_argument("--override", default="{}", help="JSON merged into MODEL's train config (as voila train's)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    source, out = Path(args.model), Path(args.out)
    if out.exists():
        raise SystemExit(f"{out} exists; name a new directory")
    try:
        override = json.loads(args.override)
    except json.JSONDecodeError as error:
        raise SystemExit(f"--override is not JSON ({error})") from error
    cfg = TrainConfig.from_dict(read_json(source / "model.json")["train_config"]).override(override)
    data = load_dataset(args.data)
    meta = model_meta(data, cfg, args.data)
    out.mkdir(parents=True)
    for name in ("transition_distilled", "transition_diffusion"):
        if component_done(source, name):
            for suffix in (".json", ".safetensors"):
                shutil.copy(source / f"{name}{suffix}", out / f"{name}{suffix}")
        elif name == "transition_diffusion":
            save_component(out, name, build_components(meta, cfg)[name], {"module": {}, "placeholder": True})
            print(f"{source} has no transition teacher: {out}'s is an untrained placeholder")
        else:
            raise SystemExit(f"{source} lacks its trained {name}")
    print(json.dumps(train_world_model(data, out, cfg, data_dir=args.data)))


if __name__ == "__main__":
    main()
