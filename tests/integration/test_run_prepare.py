"""`pegskill run`'s preparation: which model and dataset each hole gets (adaptation for unseen holes)."""

from __future__ import annotations

import types
from pathlib import Path

import numpy as np
import pytest

import skills.adaptation
import skills.cmd_run as cmd_run
from devices.errors import ConfigError
from policies.data import GridDataset

TREES = Path(__file__).resolve().parents[2] / "trees"


def _args(**kw: object) -> types.SimpleNamespace:
    base = dict(
        tree=TREES / "assembly_cell.yaml",
        hole=None,
        hole_file=None,
        policy=None,
        param=[],
        mock=[],
        align="known",
        seed=4,
        cell="sim",
        gui=False,
        placement_m=0.0,
        quiet=True,
        points=16,
    )
    base.update(kw)
    return types.SimpleNamespace(**base)


def _dataset(path: Path) -> None:
    GridDataset(
        np.zeros((1, 2)),
        np.zeros((1, 30)),
        np.zeros((1, 5, 6)),
        np.array([True]),
        np.zeros((1, 2), dtype=np.int64),
        {"hole": {"name": "x"}},
    ).save(path)


def test_unseen_holes_are_adapted_and_training_holes_use_the_shipped_model(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    shipped = tmp_path / "shipped"
    (shipped / "grids").mkdir(parents=True)
    (shipped / "pretrained.pt").write_bytes(b"stand-in")
    _dataset(shipped / "grids" / "round-20.npz")
    monkeypatch.setattr(cmd_run, "SHIPPED_DIR", shipped)
    calls = []

    def fake_adapt(hole, points=16, base=None, seed=0, progress=False, placement=None):  # type: ignore[no-untyped-def]
        calls.append((hole.name, points, seed, placement))
        out = tmp_path / f"{hole.name}-{placement}.pt"
        _dataset(out.with_suffix(".npz"))
        return out

    monkeypatch.setattr(skills.adaptation, "adapted_model_path", fake_adapt)
    prep = cmd_run.load_tree(_args(param=["first_hole=round-20", "second_hole=x-15", "second_peg=tray/x-15"]))
    assert [h.name for h in prep.holes] == ["round-20", "x-15"] and prep.policies == {"mpc"} and prep.assembly
    cmd_run.attach_models(prep, _args())
    assert calls == [("x-15", 16, 4, "disc")]
    assert prep.runtime.model_paths == {"round-20": shipped / "pretrained.pt",
                                        "x-15": tmp_path / "x-15-disc.pt"}
    assert set(prep.runtime.datasets) == {"round-20", "x-15"}
    assert prep.runtime.policy_model_paths == {}


def test_each_controller_gets_the_adaptation_it_is_validated_with(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = []

    def fake_adapt(hole, points=16, base=None, seed=0, progress=False, placement=None):  # type: ignore[no-untyped-def]
        calls.append((hole.name, placement))
        out = tmp_path / f"{hole.name}-{placement}.pt"
        _dataset(out.with_suffix(".npz"))
        return out

    trained = []

    def fake_rl_file(hole, args, placement):  # type: ignore[no-untyped-def]
        trained.append((hole.name, placement))
        return tmp_path / f"{hole.name}-rl.pt"

    monkeypatch.setattr(skills.adaptation, "adapted_model_path", fake_adapt)
    monkeypatch.setattr(cmd_run, "_rl_policy_file", fake_rl_file)
    rl = cmd_run.load_tree(_args(tree=TREES / "insertion.yaml", hole="x-15", policy="rl"))
    cmd_run.attach_models(rl, _args())
    assert calls == [("x-15", "disc")]
    assert rl.runtime.model_paths == {"x-15": tmp_path / "x-15-disc.pt"}
    # RL loads the policy trained as `pegskill evaluate` trains it (its ensemble, cached)
    assert trained == [("x-15", "disc")]
    assert rl.runtime.policy_files == {("rl", "x-15"): tmp_path / "x-15-rl.pt"}
    # Controllers on other placements: the hole's model is the disc one, RL's its own.
    monkeypatch.setitem(skills.adaptation.POLICY_PLACEMENT, "rl", "grid")
    both = cmd_run.load_tree(_args(tree=TREES / "insertion.yaml", hole="x-15", policy="mpc"))
    both.policies.add("rl")
    calls.clear()
    trained.clear()
    cmd_run.attach_models(both, _args())
    assert trained == [("x-15", "grid")]
    assert calls == [("x-15", "disc"), ("x-15", "grid")]
    assert both.runtime.model_paths == {"x-15": tmp_path / "x-15-disc.pt"}
    assert both.runtime.policy_model_paths == {("rl", "x-15"): tmp_path / "x-15-grid.pt"}
    assert set(both.runtime.policy_datasets) == {("rl", "x-15")}
    assert both.runtime.policy_files == {("rl", "x-15"): tmp_path / "x-15-rl.pt"}


def test_model_policies_without_a_shipped_model_are_bad_input(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(cmd_run, "SHIPPED_DIR", tmp_path)
    prep = cmd_run.load_tree(_args(tree=TREES / "insertion.yaml", hole="x-15", policy="mpc"))
    with pytest.raises(ConfigError, match="no shipped dynamics model .* --policy spiral"):
        cmd_run.attach_models(prep, _args())
    spiral = cmd_run.load_tree(_args(tree=TREES / "insertion.yaml", hole="x-15", policy="spiral"))
    cmd_run.attach_models(spiral, _args())
    assert spiral.runtime.model_paths == {}


def test_the_rl_policy_file_is_the_one_evaluate_trains(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import skills.evaluate
    from devices.sim.holes import get_hole

    asked = {}
    members = [tmp_path / "a.pt", tmp_path / "a.m1.pt", tmp_path / "a.m2.pt"]

    def fake_members(hole, points=16, base=None, seed=0, progress=False, placement=None, members=1):  # type: ignore[no-untyped-def]
        asked["members"] = (hole.name, points, seed, placement, members)
        return paths[:members]

    def fake_train(model_paths, dataset_path, seed, updates, progress=False, sigma_rule="dataset"):  # type: ignore[no-untyped-def]
        asked["rl"] = (model_paths, dataset_path, seed, updates, progress, sigma_rule)
        return tmp_path / "policy.pt"

    paths = members
    monkeypatch.setattr(skills.adaptation, "adapted_member_paths", fake_members)
    monkeypatch.setattr(skills.evaluate, "rl_policy_path", fake_train)
    out = cmd_run._rl_policy_file(get_hole("x-15"), _args(points=12, seed=7), "disc")
    assert out == tmp_path / "policy.pt"
    assert asked["members"] == ("x-15", 12, 7, "disc", skills.adaptation.POLICY_MEMBERS["rl"])
    assert asked["rl"] == (members, tmp_path / "a.npz", 7, None, False, "model")  # _args() is quiet
    cmd_run._rl_policy_file(get_hole("x-15"), _args(points=12, seed=7), "grid")
    assert asked["rl"][-1] == "dataset"
