"""Learned world models shipped inside the package, one directory per problem, checked on load.

By convention the directory of problem ``NAME`` is ``voila/pretrained/NAME/``. It holds what
planning needs of a ``voila train`` model directory (``model.json`` and, per component used by
:func:`voila.load_world_model` with ``diffusion=False``, ``NAME.safetensors`` + ``NAME.json``:
``transition_distilled``, ``observation_distilled``, ``likelihood`` and, where the model has them,
``observation_mean`` and ``autoencoder``: ``learning.world_model.planning_components``), each ``NAME.json`` with its
weights' sha256, as ``voila train`` writes it), without the diffusion teachers, checkpoints or
loss logs, and a ``MANIFEST.json``:

- ``files``: the sha256 of every other file of the directory;
- ``fingerprint``: the sha256 of the sorted ``name sha256`` lines of ``files``;
- ``reproduce``: the shell commands (``voila collect``, ``voila train``) that made the model;
- ``dataset_header``: the header of the dataset it was trained on; ``training``: its training summary.

:func:`load_pretrained` verifies every sha256 and the fingerprint before loading; a missing,
extra or altered file raises :class:`PretrainedModelError`, one line naming the file and the
fix (re-clone the repository, or retrain with the manifest's commands). :func:`ship` writes such
a directory from a trained model directory (``python -m voila.pretrained``).
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

from voila.learning.io import CorruptFileError, sha256_file, write_json

ROOT = Path(__file__).resolve().parent  # voila/pretrained/: one subdirectory per problem
MANIFEST = "MANIFEST.json"
MANIFEST_FORMAT = "voila-pretrained-model"
MANIFEST_VERSION = 1

__all__ = ["MANIFEST", "ROOT", "PretrainedModelError", "available", "fingerprint",
           "load_pretrained", "pretrained_dir", "read_manifest", "reproduce_commands", "ship", "verify"]


class PretrainedModelError(CorruptFileError):
    """A shipped model's directory is missing, incomplete or altered (its message is one line)."""


def fingerprint(files: dict[str, str]) -> str:
    """The sha256 of the sorted ``"name sha256"`` lines of ``files`` (name -> sha256)."""
    lines = "".join(f"{name} {files[name]}\n" for name in sorted(files))
    return hashlib.sha256(lines.encode()).hexdigest()


def available(root: str | Path = ROOT) -> list[str]:
    """The problem names with a shipped model under ``root`` (directories holding a manifest)."""
    root = Path(root)
    return sorted(p.name for p in root.iterdir() if (p / MANIFEST).is_file()) if root.is_dir() else []


def pretrained_dir(problem: str, root: str | Path = ROOT) -> Path:
    """The directory of ``problem``'s shipped model (``root/problem``); ``FileNotFoundError``
    naming the problems that have one, and how to train one, if it has none."""
    directory = Path(root) / problem
    if not directory.is_dir():
        known = ", ".join(available(root)) or "none"
        raise FileNotFoundError(f"no shipped model for {problem!r} in {root} (shipped: {known}); train one with "
                                f"`voila experiment {problem} --profile fast --out DIR` or `voila collect` + `voila train`")
    return directory


def _fix(manifest: dict | None) -> str:
    """The one-line remedy of a damaged shipped model: re-clone, or retrain with its commands."""
    commands = " && ".join(reproduce_commands(manifest)) if manifest else ""
    retrain = f"retrain with `{commands}`" if commands else "retrain it with `voila collect` + `voila train`"
    return f"re-clone the repository (or reinstall voila), or {retrain}"


def read_manifest(directory: str | Path) -> dict:
    """``directory/MANIFEST.json``, checked for its format; :class:`PretrainedModelError` otherwise."""
    path = Path(directory) / MANIFEST
    if not path.is_file():
        raise PretrainedModelError(f"{path} is missing: the shipped model is incomplete; {_fix(None)}")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise PretrainedModelError(f"{path} is not readable JSON ({error}); {_fix(None)}") from error
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT \
            or manifest.get("version") != MANIFEST_VERSION or not isinstance(manifest.get("files"), dict):
        raise PretrainedModelError(f"{path} is not a {MANIFEST_FORMAT} manifest of version {MANIFEST_VERSION}; "
                                   f"{_fix(None)}")
    return manifest


def reproduce_commands(manifest: dict) -> list[str]:
    """The shell commands that made the shipped model, in order."""
    return [str(c) for c in manifest.get("reproduce", [])]


def verify(directory: str | Path) -> dict:
    """Check every file of a shipped model against its manifest (sha256 of each, the fingerprint,
    no file missing or unlisted); returns the manifest, raises :class:`PretrainedModelError`."""
    directory = Path(directory)
    manifest = read_manifest(directory)
    files = manifest["files"]
    for name in sorted(files):
        path = directory / name
        if not path.is_file():
            raise PretrainedModelError(f"{path} is missing from the shipped model; {_fix(manifest)}")
        actual = sha256_file(path)
        if actual != files[name]:
            raise PretrainedModelError(f"{path} is damaged: sha256 {actual[:16]}... is not the manifest's "
                                       f"{str(files[name])[:16]}...; {_fix(manifest)}")
    extra = sorted(p.name for p in directory.iterdir()
                   if p.is_file() and p.name not in files and p.name != MANIFEST and not p.name.startswith("."))
    if extra:
        raise PretrainedModelError(f"{directory / extra[0]} is not part of the shipped model (its manifest lists "
                                   f"{', '.join(sorted(files))}); remove it, or {_fix(manifest)}")
    if manifest.get("fingerprint") != fingerprint(files):
        raise PretrainedModelError(f"{directory / MANIFEST}: the fingerprint does not match its files' sha256; "
                                   f"{_fix(manifest)}")
    return manifest


def load_pretrained(problem: str, device: str = "cpu", dtype: str = "float32", root: str | Path = ROOT):
    """``problem``'s shipped :class:`~voila.learning.world_model.LearnedWorldModel` (distilled
    samplers and likelihood), after :func:`verify`; the manifest is ``model.manifest``."""
    from voila.learning import load_world_model

    directory = pretrained_dir(problem, root)
    manifest = verify(directory)
    if manifest.get("problem") != problem:
        raise PretrainedModelError(f"{directory / MANIFEST} describes a model of {manifest.get('problem')!r}, "
                                   f"not of {problem!r}; {_fix(manifest)}")
    model = load_world_model(directory, device=device, dtype=dtype, diffusion=False)
    if model.meta.get("problem") != problem:
        raise PretrainedModelError(f"{directory / 'model.json'} describes a model of {model.meta.get('problem')!r}, "
                                   f"not of {problem!r}; {_fix(manifest)}")
    model.manifest = manifest
    model.directory = directory
    return model


def ship(model_dir: str | Path, reproduce: list[str], root: str | Path = ROOT, dataset_dir: str | None = None) -> Path:
    """Write ``root/PROBLEM/`` from a trained model directory: model.json, the planning
    components' safetensors + JSON, and a manifest with their sha256, ``reproduce`` (the commands
    that made the model), the dataset header and the training summary. ``dataset_dir``
    replaces model.json's absolute dataset path (e.g. the collect command's ``--out``); without
    it, a recorded path under the current directory is written relative to it (no path of this
    machine goes into the package). Replaces an existing directory of that problem; returns it."""
    from voila.learning.world_model import load_world_model, planning_components

    model_dir = Path(model_dir)
    meta = load_world_model(model_dir).meta  # the components checked against their sha256: nothing damaged is shipped
    problem = meta["problem"]
    target = Path(root) / problem
    staging = Path(root) / f".{problem}.staging"
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    if dataset_dir is None and meta.get("dataset_dir"):
        recorded, here = Path(meta["dataset_dir"]), Path.cwd().resolve()
        dataset_dir = str(recorded.relative_to(here) if recorded.is_relative_to(here) else recorded)
    write_json(staging / "model.json", {**meta, "dataset_dir": dataset_dir})
    for name in planning_components(meta):
        for suffix in (".safetensors", ".json"):
            source = model_dir / f"{name}{suffix}"
            shutil.copyfile(source, staging / source.name)
    files = {p.name: sha256_file(p) for p in sorted(staging.iterdir())}
    summary_path = model_dir / "training_summary.json"
    manifest = {
        "format": MANIFEST_FORMAT,
        "version": MANIFEST_VERSION,
        "problem": problem,
        "profile": meta["train_config"].get("profile"),
        "reproduce": list(reproduce),
        "dataset_header": meta.get("dataset_header"),
        "training": json.loads(summary_path.read_text()) if summary_path.is_file() else None,
        "files": files,
        "fingerprint": fingerprint(files),
    }
    write_json(staging / MANIFEST, manifest)
    shutil.rmtree(target, ignore_errors=True)
    staging.rename(target)
    verify(target)
    return target
