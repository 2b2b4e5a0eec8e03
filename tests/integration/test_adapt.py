"""Few-point adaptation in the simulated cell: `adapt`, the cache, and the CLI's refusals."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

import skills.adaptation as adaptation
from devices.sim.holes import get_hole
from policies.checkpoint import checkpoint_provenance, file_sha256, load_checkpoint, save_checkpoint
from policies.data import GridDataset, analytic_grid_dataset
from policies.dynamics import LSTMConfig
from policies.training import TrainConfig, new_model
from skills.cli import main


@pytest.fixture(autouse=True)
def _one_torch_thread() -> Iterator[None]:
    """Small models on a shared 2-core machine: one thread avoids oversubscription stalls."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


FAST = adaptation.AdaptConfig(train=TrainConfig(steps=10, batch_size=8, log_every=5), replay_share=0.0,
                              workers=1)


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny 'pretrained' model (its weights do not matter for these tests)."""
    torch.manual_seed(0)
    model = new_model([analytic_grid_dataset()], LSTMConfig(hidden_size=8), TrainConfig())
    path = tmp_path_factory.mktemp("base") / "base.pt"
    save_checkpoint(model, path, kind="test-base")
    return path


def test_adapt_samples_the_centre_and_spread_points_and_saves_everything(base: Path, tmp_path: Path) -> None:
    hole = get_hole("round-15")
    out = tmp_path / "round.pt"
    res = adaptation.adapt(hole, 3, base, out, seed=0, config=FAST)
    assert res.model_path == out and out.is_file()
    data = GridDataset.load(out.with_suffix(".npz"))
    assert len(data) == 3
    flat = np.ravel_multi_index(tuple(data.grid_index.T), (9, 9))
    assert flat[0] == 40 and list(flat) == FAST.point_indices(3, 0)
    # the default placement: within the 2.5 mm start disc
    assert np.all(np.linalg.norm(data.offsets_m, axis=1) <= 0.0025 + 1e-9)
    assert data.inserted[0] and not data.inserted[1:].any()
    np.testing.assert_allclose(data.goal_state(), data.states[0])
    prov = checkpoint_provenance(out)
    assert prov["hole"]["name"] == "round-15" and prov["points"] == 3 and prov["placement"] == "disc"
    assert prov["base_sha256"] == file_sha256(base)
    tuned = load_checkpoint(out)
    # Fine-tuning keeps the base model's normalisation and architecture.
    assert torch.equal(tuned.state_mean, load_checkpoint(base).state_mean)
    assert out.with_suffix(".json").is_file()


def test_adapted_model_path_caches_per_hole_points_seed_and_base(
    base: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("PEGSKILL_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(adaptation, "DEFAULT_ADAPT", FAST)
    monkeypatch.setattr(adaptation, "ADAPT_RECIPES", {"disc": FAST, "grid": replace(FAST, placement="grid")})
    hole = get_hole("x-15")
    first = adaptation.adapted_model_path(hole, points=2, base=base, seed=0)
    assert first.parent == tmp_path / "cache" / "adapted"
    assert first.with_suffix(".npz").is_file()
    mtime = first.stat().st_mtime_ns
    calls: list[int] = []
    monkeypatch.setattr(adaptation, "adapt", lambda *a, **k: calls.append(1))
    again = adaptation.adapted_model_path(hole, points=2, base=base, seed=0)
    assert again == first and first.stat().st_mtime_ns == mtime and not calls
    other_seed = adaptation.adapted_model_path(hole, points=2, base=base, seed=1)
    assert other_seed != first and calls  # not cached: it had to adapt
    calls.clear()
    grid = adaptation.adapted_model_path(hole, points=2, base=base, seed=0, placement="grid")
    assert grid != first and "-grid-" in grid.name and "-disc-" in first.name and calls
    # A different hole spec (same name, other clearance) is another cache entry.
    wider = replace(hole, clearance_m=hole.clearance_m * 1.5)
    assert adaptation.hole_key(wider) != adaptation.hole_key(hole)


def test_member_models_share_the_points_and_differ_in_training_seed(
    base: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("PEGSKILL_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(adaptation, "ADAPT_RECIPES", {"disc": FAST, "grid": replace(FAST, placement="grid")})
    hole = get_hole("x-15")
    paths = adaptation.adapted_member_paths(hole, points=2, base=base, seed=3, placement="grid", members=3)
    first = adaptation.adapted_model_path(hole, points=2, base=base, seed=3, placement="grid")
    assert paths[0] == first and [p.name for p in paths[1:]] == [f"{first.stem}.m1.pt", f"{first.stem}.m2.pt"]
    points = [GridDataset.load(p.with_suffix(".npz")) for p in paths]
    for d in points[1:]:  # no new probes: the same points and states
        np.testing.assert_array_equal(d.offsets_m, points[0].offsets_m)
        np.testing.assert_array_equal(d.states, points[0].states)
    prov = [checkpoint_provenance(p) for p in paths]
    assert [q["train_config"]["seed"] for q in prov] == [3, 3 + adaptation.MEMBER_SEED_STRIDE,
                                                         3 + 2 * adaptation.MEMBER_SEED_STRIDE]
    assert [q["member"] for q in prov] == [0, 1, 2] and {q["placement"] for q in prov} == {"grid"}
    weights = [next(iter(load_checkpoint(p).lstm.parameters())) for p in paths]
    assert not torch.equal(weights[0], weights[1]) and not torch.equal(weights[1], weights[2])
    # cached: asking again (or for fewer) fine-tunes nothing
    monkeypatch.setattr(adaptation, "adapt", lambda *a, **k: pytest.fail("re-adapted a cached member"))
    assert adaptation.adapted_member_paths(hole, points=2, base=base, seed=3, placement="grid",
                                           members=2) == paths[:2]
    with pytest.raises(ValueError, match="members"):
        adaptation.adapted_member_paths(hole, points=2, base=base, seed=3, members=0)


def test_cli_adapt_refuses_a_corrupt_model_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    out = tmp_path / "out.pt"
    code = main(["adapt", "--hole", "x-15", "--points", "2", "--model", str(bad), "--out", str(out),
                 "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and str(bad) in err
    assert not out.exists() and not out.with_suffix(".npz").exists()


def test_cli_adapt_refuses_bad_points_and_unknown_hole(base: Path, tmp_path: Path) -> None:
    out = tmp_path / "out.pt"
    assert main(["adapt", "--hole", "x-15", "--points", "0", "--model", str(base), "--out", str(out)]) == 2
    assert main(["adapt", "--hole", "no-such-hole", "--model", str(base), "--out", str(out)]) == 2
    assert not out.exists()


def test_cli_adapt_places_the_points_as_asked(base: Path, tmp_path: Path) -> None:
    out = tmp_path / "disc.pt"
    argv = ["adapt", "--hole", "round-15", "--points", "5", "--model", str(base), "--steps", "5",
            "--workers", "1", "--no-progress"]
    assert main([*argv, "--disc-radius-mm", "1.0", "--out", str(out)]) == 0
    disc = GridDataset.load(out.with_suffix(".npz"))
    # the centre and its four 1 mm neighbours: all the points of a 1 mm disc
    assert sorted(map(tuple, np.round(disc.offsets_m * 1e3).astype(int).tolist())) == [
        (-1, 0), (0, -1), (0, 0), (0, 1), (1, 0)]
    assert checkpoint_provenance(out)["placement"] == "disc"
    grid = tmp_path / "grid.pt"
    assert main([*argv, "--placement", "grid", "--out", str(grid)]) == 0
    spread = GridDataset.load(grid.with_suffix(".npz"))
    assert np.abs(spread.offsets_m).max() == pytest.approx(0.004)  # out to the grid's corners
    assert checkpoint_provenance(grid)["train_config"]["steps"] == 5
    assert main([*argv, "--disc-radius-mm", "0", "--out", str(tmp_path / "bad.pt")]) == 2
    assert not (tmp_path / "bad.pt").exists()
    # --members: more models on the same points, other training seeds
    ens = tmp_path / "ens.pt"
    assert main([*argv, "--placement", "grid", "--members", "2", "--out", str(ens)]) == 0
    member = tmp_path / "ens.m1.pt"
    np.testing.assert_array_equal(GridDataset.load(member.with_suffix(".npz")).offsets_m,
                                  GridDataset.load(ens.with_suffix(".npz")).offsets_m)
    assert checkpoint_provenance(member)["member"] == 1
    assert main([*argv, "--members", "0", "--out", str(tmp_path / "bad.pt")]) == 2
    assert not (tmp_path / "bad.pt").exists()
