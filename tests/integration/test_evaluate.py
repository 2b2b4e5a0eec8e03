"""Closed-loop trials on the pybullet cell: the episode runner, `evaluate`, and the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from devices.sim import open_sim_cell
from devices.sim.holes import get_hole
from policies.baselines import RandomWalkPolicy, SpiralPolicy
from skills.cli import main
from skills.episode import EpisodeConfig, run_episode
from skills.evaluate import EvalConfig, TrialConfig, evaluate, markdown_table, run_trial


@pytest.fixture(scope="module")
def round15():  # type: ignore[no-untyped-def]
    cell = open_sim_cell(get_hole("round-15"))
    yield cell
    cell.close()


def test_spiral_finds_the_hole_and_the_clock_counts_robot_time(round15) -> None:  # type: ignore[no-untyped-def]
    spiral = SpiralPolicy()
    budget = spiral.steps_to_cover(0.0025)
    res = run_episode(
        round15, spiral, None, np.array([0.0, -0.0021]), EpisodeConfig(max_steps=budget), seed=0
    )
    assert res.error is None
    assert res.success
    assert 1 <= res.steps <= budget
    assert res.inserted[-1] and not res.inserted[:-1].any()
    # the last probe is within the insertion tolerance, the first 2.1 mm out
    assert res.distances_m[0] == pytest.approx(0.0021)
    assert res.distances_m[-1] < 0.0006
    # every press moves the arm at finite speeds: time grows with presses
    assert res.robot_time_s > 0.1 * len(res.offsets_m)
    np.testing.assert_allclose(np.cumsum(res.actions_m, axis=0)[-1] + [0.0, -0.0021], res.offsets_m[-1])


def test_multipose_states_are_recorded_for_state_policies(round15) -> None:  # type: ignore[no-untyped-def]
    res = run_episode(
        round15, RandomWalkPolicy(), None, np.array([0.002, 0.0]), EpisodeConfig(max_steps=2), seed=1
    )
    assert res.steps == 2 or res.success
    measured = res.states[: res.steps]
    # not in: the upright press stopped on the force threshold, and the 30-d states differ
    assert np.all(np.abs(measured[:, 2]) >= EpisodeConfig().probe.f_max_n)
    assert np.linalg.norm(measured[0] - measured[-1]) > 0 or len(measured) == 1


class _Scripted(RandomWalkPolicy):
    """Moves by `move`, then offers `others` (moves from the same point) for presses."""

    def __init__(self, move: tuple[float, float], others: list[tuple[float, float]]) -> None:
        super().__init__()
        self.move, self.others = np.array(move), np.array(others).reshape(-1, 2)
        self.missed: list[np.ndarray] = []  # what the runner said was pressed, per round

    def propose(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return self.move

    def alternatives(self, states: np.ndarray, actions: np.ndarray, action: np.ndarray,
                     missed: np.ndarray | None = None) -> np.ndarray:
        self.missed.append(np.zeros((0, 2)) if missed is None else np.array(missed))
        return self.others


def test_presses_after_a_missed_move_find_the_hole_without_a_second_probe(round15) -> None:  # type: ignore[no-untyped-def]
    start = np.array([0.0, -0.0021])
    # the move lands 0.9 mm short, the first alternative 1.0 mm off, the second on the hole
    policy = _Scripted((0.0, 0.0012), [(0.0005, 0.0012), (0.0, 0.0021)])
    res = run_episode(round15, policy, None, start, EpisodeConfig(max_steps=6), seed=0)
    assert res.success and res.error is None
    assert res.steps == 1 and res.presses == 3
    np.testing.assert_allclose(res.actions_m, [[0.0, 0.0021]])  # the move made to the hit
    np.testing.assert_allclose(res.offsets_m, [start, [0.0, 0.0]], atol=1e-12)
    assert res.inserted.tolist() == [False, True]
    # one probe and three presses: less robot time than two probes
    probe_only = run_episode(round15, _Scripted((0.0, 0.0012), []), None, start,
                             EpisodeConfig(max_steps=1), seed=0)
    assert not probe_only.success and probe_only.presses == 0 and len(probe_only.offsets_m) == 2
    assert res.robot_time_s < 1.5 * probe_only.robot_time_s


def test_presses_after_the_last_move_are_its_final_check(round15) -> None:  # type: ignore[no-untyped-def]
    start = np.array([0.0, -0.0021])
    res = run_episode(round15, _Scripted((0.0, 0.0012), [(0.0005, 0.0012)]), None, start,
                      EpisodeConfig(max_steps=1), seed=0)
    assert not res.success and res.steps == 1 and res.presses == 2
    # no press repeated after the budget: the moved-to point is recorded as the final check
    np.testing.assert_allclose(res.offsets_m, [start, [0.0, -0.0009]], atol=1e-12)
    assert res.inserted.tolist() == [False, False] and not res.states[-1].any()


def test_the_policy_hears_which_points_missed_in_earlier_rounds(round15) -> None:  # type: ignore[no-untyped-def]
    start = np.array([0.0, -0.0030])
    policy = _Scripted((0.0, 0.0007), [(0.0005, 0.0007)])
    res = run_episode(round15, policy, None, start, EpisodeConfig(max_steps=2), seed=0)
    assert not res.success and res.presses == 4
    # round 1 nothing; round 2, from (0, -2.3) mm: its own round-1 presses, the moved-to
    # point (here) and (0.5, 0) mm from it, in moves from the new position
    assert len(policy.missed) == 2 and policy.missed[0].shape == (0, 2)
    np.testing.assert_allclose(policy.missed[1], [[0.0, 0.0], [0.0005, 0.0]], atol=1e-12)


def test_a_policy_that_ranks_its_own_move_gets_only_its_points_pressed(round15) -> None:  # type: ignore[no-untyped-def]
    start = np.array([0.0, -0.0021])
    # RL's way (`press_move_first` False): the moved-to point only where the policy ranks it
    policy = _Scripted((0.0, 0.0012), [(0.0005, 0.0012), (0.0, 0.0021)])
    policy.press_move_first = False
    res = run_episode(round15, policy, None, start, EpisodeConfig(max_steps=6), seed=0)
    assert res.success and res.steps == 1 and res.presses == 2
    # left out and all missed: the moved-to point is not pressed, so after the last move the
    # upright press of the final check measures it (a press, no state)
    policy = _Scripted((0.0, 0.0012), [(0.0005, 0.0012)])
    policy.press_move_first = False
    res = run_episode(round15, policy, None, start, EpisodeConfig(max_steps=1), seed=0)
    assert not res.success and res.presses == 1
    np.testing.assert_allclose(res.offsets_m, [start, [0.0, -0.0009]], atol=1e-12)
    assert res.inserted.tolist() == [False, False]


def test_trials_are_pure_functions_of_config_and_seed() -> None:
    hole = get_hole("round-15")
    ep = EpisodeConfig(max_steps=3)
    a = run_trial(TrialConfig(hole=hole, policy="random", seed=4, trial=2, episode=ep))
    run_trial(TrialConfig(hole=hole, policy="random", seed=4, trial=3, episode=ep))  # another in between
    b = run_trial(TrialConfig(hole=hole, policy="random", seed=4, trial=2, episode=ep))
    assert a["start_m"] == b["start_m"]
    np.testing.assert_allclose(a["offsets_m"], b["offsets_m"])
    assert 0.0015 <= np.linalg.norm(a["start_m"]) <= 0.0025


def test_evaluate_spiral_report_and_table() -> None:
    rep = evaluate(
        [get_hole("round-15")],
        EvalConfig(policies=("spiral", "random"), trials=2, workers=1, episode=EpisodeConfig(max_steps=2)),
    )
    rows = {r["summary"]["policy"]: r["summary"] for r in rep["results"]}
    spiral = rows["spiral"]
    assert spiral["max_steps"] == SpiralPolicy().steps_to_cover(0.0025)  # its own press budget
    assert spiral["successes"] == 2
    assert spiral["ci95"][0] < 1.0 == spiral["ci95"][1]
    assert len(spiral["distance_per_step_mm"]) == spiral["max_steps"] + 1
    assert rows["random"]["max_steps"] == 2
    table = markdown_table(rep)
    assert "| round-15 | spiral |" in table and "| round-15 | random |" in table
    assert rep["config"]["holes"] == ["round-15"]


def test_evaluate_adapts_each_model_policy_with_its_placement(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import skills.adaptation
    from policies.data import GridDataset

    asked = []

    def fake_adapt(hole, points=16, base=None, seed=0, progress=False, placement=None):  # type: ignore[no-untyped-def]
        asked.append((hole.name, points, placement))
        out = tmp_path / f"{hole.name}-{placement}.pt"
        GridDataset(np.array([[0.0, 0.0], [0.001, 0.0]]), np.eye(2, 30), np.zeros((2, 5, 6)),
                    np.array([True, False]), np.array([[4, 4], [5, 4]]), {"hole": {"name": hole.name}}
                    ).save(out.with_suffix(".npz"))
        return out

    monkeypatch.setattr(skills.adaptation, "adapted_model_path", fake_adapt)
    rep = evaluate([get_hole("round-15")], EvalConfig(policies=("nn", "spiral"), trials=1, workers=1,
                                                      episode=EpisodeConfig(max_steps=1)))
    assert asked == [("round-15", 16, "disc")]  # the spiral needs no model
    rows = {r["summary"]["policy"]: r["summary"] for r in rep["results"]}
    assert rows["nn"]["placement"] == "disc" and rows["nn"]["model"] == str(tmp_path / "round-15-disc.pt")
    assert rows["spiral"]["placement"] is None
    assert skills.adaptation.placement_for("rl") == "disc"
    assert skills.adaptation.placement_for("rl", presses=False) == "grid"
    assert skills.adaptation.placement_for("mpc", presses=False) == "disc"


def test_cli_evaluate_writes_json_table_plots(tmp_path: Path) -> None:
    out = tmp_path / "eval.json"
    code = main(
        [
            "evaluate",
            "--policy",
            "spiral",
            "--holes",
            "round-15",
            "--trials",
            "1",
            "--workers",
            "1",
            "--json",
            str(out),
            "--no-progress",
        ]
    )
    assert code == 0
    rep = json.loads(out.read_text())
    assert rep["results"][0]["summary"]["trials"] == 1
    assert out.with_suffix(".md").read_text().startswith("| hole |")
    assert (tmp_path / "eval-spiral-distance.png").stat().st_size > 1000


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--policy", "ppo"], "--policy"),
        (["--policy", "spiral", "--holes", "no-such-hole"], "no-such-hole"),
        (["--policy", "mpc", "--model", "/nonexistent.pt"], "--model"),
        (["--policy", "spiral", "--trials", "0"], "--trials"),
        (["--policy", "mpc", "--points", "0"], "--points"),
    ],
)
def test_cli_bad_input_exits_2_without_output(tmp_path: Path, capsys, argv: list[str], message: str) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "eval.json"
    assert main(["evaluate", *argv, "--json", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not out.exists()


def test_the_rl_policy_is_trained_once_per_set_of_member_models(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import torch

    import skills.adaptation
    from policies.checkpoint import save_checkpoint
    from policies.data import analytic_grid_dataset
    from policies.dynamics import LSTMDynamics
    from policies.rl import RLPolicy
    from skills.evaluate import rl_policy_path

    torch.set_num_threads(1)
    data = analytic_grid_dataset()
    s = torch.as_tensor(data.states, dtype=torch.float32)
    models = []
    for j in range(2):
        torch.manual_seed(j)
        path = tmp_path / ("m.pt" if j == 0 else "m.m1.pt")
        save_checkpoint(LSTMDynamics(state_mean=s.mean(0), state_std=s.std(0)), path)
        models.append(path)
    data.save(models[0].with_suffix(".npz"))
    pair = rl_policy_path(models, models[0].with_suffix(".npz"), seed=0, updates=2)
    assert pair.parent == tmp_path and "-x2-" in pair.name
    policy = RLPolicy.load(pair)
    assert len(policy.actors) == 2 and policy.meta["models"] == [str(m) for m in models]
    mtime = pair.stat().st_mtime_ns
    assert rl_policy_path(models, models[0].with_suffix(".npz"), seed=0, updates=2) == pair
    assert pair.stat().st_mtime_ns == mtime  # cached, not retrained
    single = rl_policy_path(models[:1], models[0].with_suffix(".npz"), seed=0, updates=2)
    assert single != pair and len(RLPolicy.load(single).actors) == 1
    # evaluate asks for POLICY_MEMBERS["rl"] models unless told otherwise
    asked = []

    def fake_members(hole, points=16, base=None, seed=0, progress=False, placement=None, members=1):  # type: ignore[no-untyped-def]
        asked.append((placement, members))
        return models[:members]

    monkeypatch.setattr(skills.adaptation, "adapted_member_paths", fake_members)
    rules = []

    def fake_train(paths, *a, **k):  # type: ignore[no-untyped-def]
        rules.append(k["sigma_rule"])
        return pair if len(paths) == 2 else single

    monkeypatch.setattr("skills.evaluate.rl_policy_path", fake_train)
    monkeypatch.setitem(skills.adaptation.POLICY_MEMBERS, "rl", 2)
    ep = EpisodeConfig(max_steps=1)
    rep = evaluate([get_hole("round-15")], EvalConfig(policies=("rl",), trials=1, workers=1, episode=ep))
    assert asked == [("disc", 2)] and rep["results"][0]["summary"]["rl_policy"] == str(pair)
    assert rules == ["model"]
    rep = evaluate([get_hole("round-15")], EvalConfig(policies=("rl",), trials=1, workers=1, episode=ep,
                                                      rl_members=1, rl_presses=0))
    assert asked[-1] == ("grid", 1) and rep["results"][0]["summary"]["rl_policy"] == str(single)
    assert rules[-1] == "dataset"  # one move per probe: the paper's policy, on the whole grid
    with pytest.raises(ValueError, match="rl_members"):
        EvalConfig(policies=("rl",), rl_members=0)


def test_presses_per_policy_follow_the_options() -> None:
    from policies.mpc import MPCConfig
    from policies.rl import RL_PRESSES

    cfg = EvalConfig(policies=("mpc", "rl", "nn"))
    assert (cfg.presses("mpc"), cfg.presses("rl"), cfg.presses("nn")) == (MPCConfig().presses, RL_PRESSES, 0)
    off = EvalConfig(policies=("mpc", "rl"), mpc_options=(("presses", 0),), rl_presses=0)
    assert (off.presses("mpc"), off.presses("rl")) == (0, 0)
