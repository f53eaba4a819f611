"""Safe, atomic files: safetensors for arrays and weights, JSON for headers and configs.

Never pickle. Every write goes to a temporary file in the destination's directory, is flushed
to disk, then renamed over the destination with ``os.replace`` (atomic on POSIX), so an
interrupted write leaves either the old file or none, never a truncated one.
Every read names the file and what is wrong with it. Weights and datasets are checked by
content: :func:`write_tensors` returns the sha256 of the bytes it wrote, their JSON companion
records it (written after the data), and :func:`check_sha256` compares a file with it. An
optimiser's state goes into safetensors as flat tensors (:func:`flatten_optimizer`,
:func:`unflatten_optimizer`), its param groups into JSON.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save

__all__ = ["CorruptFileError", "check_sha256", "flatten_optimizer", "read_json", "read_tensors", "sha256_file",
           "unflatten_optimizer", "write_json", "write_tensors", "write_text"]
_CHUNK = 1 << 20


class CorruptFileError(ValueError):
    """A file exists but cannot be read as what it should be (truncated, wrong format, bad values)."""


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a directory; give a file path to write to")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def sha256_file(path: str | Path) -> str:
    """The hex sha256 of the file at ``path``."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(_CHUNK), b""):
            digest.update(block)
    return digest.hexdigest()


def check_sha256(path: str | Path, expected: str, recorded_in: str | Path, fix: str) -> None:
    """Raise :class:`CorruptFileError` naming ``path``, ``recorded_in`` (where ``expected`` was
    recorded) and ``fix`` (what recreates the file) unless the file's sha256 is ``expected``."""
    actual = sha256_file(path)
    if actual != expected:
        raise CorruptFileError(f"{path} is damaged or altered: its sha256 {actual[:12]}... is not the "
                               f"{str(expected)[:12]}... recorded in {recorded_in}; {fix}")


def write_tensors(path: str | Path, tensors: dict[str, torch.Tensor], metadata: dict | None = None) -> str:
    """Write ``tensors`` (contiguous CPU copies) and a JSON ``metadata`` dict atomically as
    safetensors; returns the sha256 of the file written.

    The metadata is stored as one JSON string under the safetensors metadata key ``"json"``. The
    same tensors and metadata give the same bytes, so the same sha256.
    """
    cpu = {k: v.detach().to("cpu").contiguous() for k, v in tensors.items()}
    meta = {"json": json.dumps(metadata or {}, sort_keys=True)}
    data = save(cpu, metadata=meta)
    _atomic_write_bytes(Path(path), data)
    return hashlib.sha256(data).hexdigest()


def read_tensors(path: str | Path, device: str | torch.device = "cpu",
                 fix: str = "delete it and recreate it") -> tuple[dict[str, torch.Tensor], dict]:
    """Read a file written by :func:`write_tensors`: ``(tensors, metadata)``.

    Raises ``FileNotFoundError`` if missing and :class:`CorruptFileError` (ending with ``fix``) if unreadable.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist")
    try:
        tensors = load_file(str(path), device=str(device))
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as f:
            raw = (f.metadata() or {}).get("json", "{}")
        metadata = json.loads(raw)
    except (SafetensorError, OSError, json.JSONDecodeError, RuntimeError, ValueError) as error:
        raise CorruptFileError(f"{path} is not a readable safetensors file ({error}); {fix}") from error
    return tensors, metadata


def write_json(path: str | Path, obj) -> None:
    """Write ``obj`` as indented JSON, atomically."""
    _atomic_write_bytes(Path(path), (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) atomically."""
    _atomic_write_bytes(Path(path), text.encode())


def read_json(path: str | Path) -> dict:
    """Read a JSON object; ``FileNotFoundError`` if missing, :class:`CorruptFileError` if not JSON."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist")
    try:
        obj = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise CorruptFileError(f"{path} is not valid JSON ({error})") from error
    if not isinstance(obj, dict):
        raise CorruptFileError(f"{path} should hold a JSON object, got {type(obj).__name__}")
    return obj


def flatten_optimizer(optimizer: torch.optim.Optimizer, prefix: str) -> tuple[dict[str, torch.Tensor], list]:
    """An optimiser's state as flat tensors ``{PREFIX.<param index>.<key>: tensor}`` (non-tensor
    values as 0-d tensors) plus its param groups (JSON-able)."""
    state = optimizer.state_dict()
    tensors = {}
    for index, entry in state["state"].items():
        for key, value in entry.items():
            tensors[f"{prefix}.{index}.{key}"] = value if torch.is_tensor(value) else torch.tensor(value)
    return tensors, state["param_groups"]


def unflatten_optimizer(optimizer: torch.optim.Optimizer, prefix: str, tensors: dict[str, torch.Tensor],
                        groups: list) -> None:
    """Load what :func:`flatten_optimizer` gave into ``optimizer`` (moved to its parameters' device
    by ``Optimizer.load_state_dict``); keys not starting with ``PREFIX.`` are ignored."""
    state: dict[int, dict] = {}
    for key, value in tensors.items():
        if key.startswith(prefix + "."):
            index, name = key[len(prefix) + 1 :].split(".", 1)
            state.setdefault(int(index), {})[name] = value
    optimizer.load_state_dict({"state": state, "param_groups": groups})
