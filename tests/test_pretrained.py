import json
import shutil

import pytest
import torch

from voila.learning.world_model import planning_components
from voila.planning import make_planner
from voila.pretrained import (MANIFEST, ROOT, PretrainedModelError, available, load_pretrained,
                              read_manifest, ship, verify)
from voila.problems import DEFAULT_PROBLEM, make


@pytest.fixture
def shipped_copy(tmp_path):
    """A copy of the shipped model of the default problem under a tmp root (same layout)."""
    shutil.copytree(ROOT / DEFAULT_PROBLEM, tmp_path / DEFAULT_PROBLEM)
    return tmp_path


def test_the_shipped_model_holds_what_planning_needs_and_how_to_remake_it():
    assert DEFAULT_PROBLEM in available()
    directory = ROOT / DEFAULT_PROBLEM
    manifest = verify(directory)
    meta = json.loads((directory / "model.json").read_text())
    expected = {"model.json", *(f"{n}{s}" for n in planning_components(meta) for s in (".safetensors", ".json"))}
    assert set(manifest["files"]) == expected  # no diffusion teachers, checkpoints or logs
    assert sum((directory / name).stat().st_size for name in expected) < 5_000_000
    collect, train = manifest["reproduce"]
    assert collect.startswith(f"voila collect {DEFAULT_PROBLEM} ") and f"voila train {DEFAULT_PROBLEM} " in train
    header = manifest["dataset_header"]
    for option, key in (("--transitions", "num_transitions"), ("--seed", "seed"), ("--envs", "num_envs"),
                        ("--episode-length", "episode_length")):
        assert f"{option} {header[key]} " in collect
    assert f"--profile {manifest['profile']} " in train
    assert json.loads((directory / "model.json").read_text())["dataset_header"] == header


@pytest.mark.filterwarnings("ignore")
def test_the_shipped_model_loads_and_plans_one_step():
    model = load_pretrained(DEFAULT_PROBLEM)
    assert "transition_diffusion" not in model.components and model.manifest["problem"] == DEFAULT_PROBLEM
    problem = make(DEFAULT_PROBLEM)
    belief = problem.initial_belief(500, generator=torch.Generator().manual_seed(0))
    planner = make_planner("vopp", problem.task, model, seed=0,
                           options=problem.spec.planner_options.get("vopp", {}))
    action, info = planner.plan(belief, 0.05)
    assert 0 <= int(action) < model.num_actions
    next_states = model.sample_next_states(belief.particles, torch.full((500,), int(action)))
    assert next_states.shape == belief.particles.shape and bool(torch.isfinite(next_states).all())


def test_a_damaged_shipped_file_fails_with_a_one_line_error_naming_it_and_the_fix(shipped_copy):
    path = shipped_copy / DEFAULT_PROBLEM / "transition_distilled.safetensors"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte in the weights: still a readable safetensors file
    path.write_bytes(bytes(data))
    with pytest.raises(PretrainedModelError, match=r"transition_distilled\.safetensors is damaged") as error:
        load_pretrained(DEFAULT_PROBLEM, root=shipped_copy)
    message = str(error.value)
    assert "\n" not in message and "re-clone" in message and "voila train" in message and "voila collect" in message


def test_a_missing_extra_or_relabelled_file_fails_by_name(shipped_copy):
    directory = shipped_copy / DEFAULT_PROBLEM
    (directory / "likelihood.json").unlink()
    with pytest.raises(PretrainedModelError, match=r"likelihood\.json is missing"):
        load_pretrained(DEFAULT_PROBLEM, root=shipped_copy)
    shutil.copyfile(ROOT / DEFAULT_PROBLEM / "likelihood.json", directory / "likelihood.json")
    (directory / "stray.bin").write_bytes(b"x")
    with pytest.raises(PretrainedModelError, match=r"stray\.bin is not part of the shipped model"):
        verify(directory)
    (directory / "stray.bin").unlink()
    manifest = read_manifest(directory)
    (directory / MANIFEST).write_text(json.dumps({**manifest, "fingerprint": "0" * 64}))
    with pytest.raises(PretrainedModelError, match="fingerprint"):
        verify(directory)
    (directory / MANIFEST).unlink()
    with pytest.raises(PretrainedModelError, match=r"MANIFEST\.json is missing"):
        load_pretrained(DEFAULT_PROBLEM, root=shipped_copy)


def test_a_problem_without_a_shipped_model_says_how_to_train_one(tmp_path):
    with pytest.raises(FileNotFoundError, match="no shipped model for 'my-problem'.*voila experiment my-problem"):
        load_pretrained("my-problem", root=tmp_path)


def test_ship_writes_the_same_files_from_a_model_directory(tmp_path):
    shipped = ROOT / DEFAULT_PROBLEM
    manifest = read_manifest(shipped)
    dataset_dir = json.loads((shipped / "model.json").read_text())["dataset_dir"]
    target = ship(shipped, manifest["reproduce"], root=tmp_path, dataset_dir=dataset_dir)
    assert target == tmp_path / DEFAULT_PROBLEM
    again = verify(target)
    assert again["files"] == manifest["files"] and again["fingerprint"] == manifest["fingerprint"]


def test_ship_writes_a_dataset_path_under_the_current_directory_relative_to_it(tmp_path, monkeypatch):
    """A model.json records its dataset's absolute path; the package gets it relative to where
    ``ship`` runs, not a path of the machine that shipped it."""
    shipped = ROOT / DEFAULT_PROBLEM
    model = tmp_path / "model"
    shutil.copytree(shipped, model)
    meta = json.loads((model / "model.json").read_text())
    (model / "model.json").write_text(json.dumps({**meta, "dataset_dir": str(tmp_path / "runs" / "data")}))
    monkeypatch.chdir(tmp_path)
    target = ship(model, ["voila train ..."], root=tmp_path / "out")
    assert json.loads((target / "model.json").read_text())["dataset_dir"] == "runs/data"
