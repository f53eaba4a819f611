"""Checkpoints of a training run: safetensors (tensors) + JSON (everything else), never pickle.

A run directory holds ``checkpoint_<transitions>.safetensors`` / ``.json`` pairs and
``latest.json`` naming the newest complete pair. Each file is written to a temporary name and
renamed over its destination (``os.replace``, atomic on POSIX); ``latest.json`` is written
last, so an interruption at any point leaves the previous checkpoint in force. The two files
of a pair carry the same ``transitions`` count, checked on load.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file

from voila.learning.io import write_text

FORMAT = "voila-rsac/1"
LATEST = "latest.json"


class CorruptCheckpointError(ValueError):
    """A checkpoint file exists but cannot be read, or its two halves disagree."""


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise CorruptCheckpointError(f"{path} is not readable JSON ({error}); delete the run directory or restore it") from error


def save_checkpoint(run_dir: str | Path, tensors: dict[str, torch.Tensor], header: dict, keep: int = 2) -> Path:
    """Write one checkpoint (``header["transitions"]`` names it), point ``latest.json`` at it, and
    delete all but the newest ``keep`` checkpoints. Returns the safetensors path."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    name = f"checkpoint_{int(header['transitions']):010d}"
    weights, meta = run_dir / f"{name}.safetensors", run_dir / f"{name}.json"
    tmp = weights.with_name(weights.name + ".tmp")
    contiguous = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
    save_file(contiguous, str(tmp), metadata={"format": FORMAT, "transitions": str(header["transitions"])})
    os.replace(tmp, weights)
    write_text(meta, json.dumps({"format": FORMAT, **header}, indent=1))
    write_text(run_dir / LATEST, json.dumps({"checkpoint": name}))
    old = sorted(p.stem for p in run_dir.glob("checkpoint_*.json"))
    for stem in old[:-keep] if keep > 0 else []:
        for suffix in (".safetensors", ".json"):
            (run_dir / f"{stem}{suffix}").unlink(missing_ok=True)
    return weights


def latest_checkpoint(run_dir: str | Path) -> str | None:
    """The newest checkpoint's name in ``run_dir``, or None if the directory has none."""
    pointer = Path(run_dir) / LATEST
    if not pointer.exists():
        return None
    name = _read_json(pointer).get("checkpoint")
    if not isinstance(name, str):
        raise CorruptCheckpointError(f"{pointer} does not name a checkpoint")
    return name


def load_checkpoint(run_dir: str | Path, prefixes: tuple[str, ...] | None = None) -> tuple[dict[str, torch.Tensor], dict]:
    """``(tensors, header)`` of the newest checkpoint; only keys starting with ``prefixes`` if given.

    Raises ``FileNotFoundError`` if ``run_dir`` holds no checkpoint, ``CorruptCheckpointError``
    (a ``ValueError``) if it cannot be read.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir} is not a directory (expected an RSAC run directory)")
    name = latest_checkpoint(run_dir)
    if name is None:
        raise FileNotFoundError(f"{run_dir} holds no RSAC checkpoint ({LATEST} is missing); train one with `voila baseline rsac`")
    weights, meta = run_dir / f"{name}.safetensors", run_dir / f"{name}.json"
    for path in (weights, meta):
        if not path.exists():
            raise CorruptCheckpointError(f"{LATEST} names {name} but {path} is missing")
    header = _read_json(meta)
    if header.get("format") != FORMAT:
        raise CorruptCheckpointError(f"{meta} has format {header.get('format')!r}, expected {FORMAT!r}")
    tensors: dict[str, torch.Tensor] = {}
    try:
        with safe_open(str(weights), framework="pt") as f:
            stored = (f.metadata() or {}).get("transitions")
            if stored != str(header.get("transitions")):
                raise CorruptCheckpointError(
                    f"{weights} is of transition {stored} but {meta} of {header.get('transitions')}: the pair is inconsistent"
                )
            for key in f.keys():
                if prefixes is None or key.startswith(prefixes):
                    tensors[key] = f.get_tensor(key)
    except SafetensorError as error:
        raise CorruptCheckpointError(f"{weights} is not a readable safetensors file ({error})") from error
    return tensors, header
