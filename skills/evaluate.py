"""Closed-loop evaluation of the controllers on sim holes, against the paper's Table I.

A trial is a pure function of its `TrialConfig` (hole, policy, model and dataset paths,
episode settings, seed, trial index): the start offset and the sensor noise are drawn from
(seed, trial), so trials can run in any order and on any worker. They are mapped through
the one executor seam of `skills.sampling`. Each worker process keeps one sim cell per
hole and one policy per (policy, model) between trials.

Per hole it reports the success rate with a 95 % Wilson interval, mean steps, simulated
robot time per trial and per success, and the distance to the hole after every step; it
writes the JSON (config next to results), a markdown table beside the paper's Table I and
PNG plots of distance per step like the paper's Fig. 5(e, f).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from devices.sim.holes import HoleSpec
from policies.data import GridDataset
from policies.policy import MoveLimits, Policy
from skills.episode import EpisodeConfig, run_episode, start_offset

log = logging.getLogger(__name__)

#: The paper's Table I (success rate over 100 real-robot trials): hole -> (MPC, model-based RL).
PAPER_TABLE_I: dict[str, tuple[float, float]] = {
    "round-15": (0.93, 1.00),
    "square-15": (0.87, 0.98),
    "triangle-15": (0.81, 0.95),
    "ellipse-15": (0.85, 0.97),
    "hexagon-15": (0.83, 0.92),
    "x-15": (0.80, 0.89),
}
TABLE_I_HOLES = tuple(PAPER_TABLE_I)
#: Policies that need the (adapted) dynamics model, or its sampled points.
MODEL_POLICIES = ("mpc", "rl", "nn")
GOAL_SUCCESS = 0.95


@dataclass(frozen=True)
class TrialConfig:
    """Everything one trial depends on.

    Attributes:
        hole: the hole the trial is on.
        policy: registry name of the controller.
        seed: the evaluation's seed.
        trial: the trial's index (with `seed`, draws the start offset and the sensor noise).
        episode: the trial's settings.
        limits: the policy's move limits.
        model_path: the dynamics checkpoint (mpc, rl training), or None.
        dataset_path: the sampled points (goal state, nn), or None.
        rl_path: a trained RL policy file, or None.
        options: extra `make_policy` options, as sorted (key, value) pairs.
    """

    hole: HoleSpec
    policy: str
    seed: int
    trial: int
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
    limits: MoveLimits = field(default_factory=MoveLimits)
    model_path: str | None = None
    dataset_path: str | None = None
    rl_path: str | None = None
    options: tuple[tuple[str, Any], ...] = ()


# Per-worker caches: one sim cell per hole, one policy per (policy, files, options).
_CELLS: dict[str, Any] = {}
_POLICIES: dict[tuple[Any, ...], tuple[Policy, np.ndarray | None]] = {}


def _cell_for(hole: HoleSpec) -> Any:
    from skills.adaptation import hole_key

    key = hole_key(hole)
    if key not in _CELLS:
        from devices.sim import open_sim_cell

        _CELLS[key] = open_sim_cell(hole, seed=0)
    return _CELLS[key]


def close_worker_cells() -> None:
    """Close this process's cached sim cells (the executor's workers exit anyway)."""
    for cell in _CELLS.values():
        cell.close()
    _CELLS.clear()
    _POLICIES.clear()


def _policy_for(cfg: TrialConfig) -> tuple[Policy, np.ndarray | None]:
    key = (cfg.policy, cfg.model_path, cfg.dataset_path, cfg.rl_path, cfg.options, cfg.limits)
    if key not in _POLICIES:
        import torch

        from policies.checkpoint import load_checkpoint
        from policies.registry import make_policy

        torch.set_num_threads(1)
        model = load_checkpoint(cfg.model_path) if cfg.model_path and cfg.policy in ("mpc", "rl") else None
        dataset = GridDataset.load(cfg.dataset_path) if cfg.dataset_path else None
        options = dict(cfg.options)
        if cfg.policy == "rl":
            if cfg.rl_path is None:
                raise ValueError("trials of the rl policy need a trained policy file (rl_path)")
            options["policy_path"] = cfg.rl_path
        policy = make_policy(cfg.policy, model, dataset, cfg.limits, cfg.seed, **options)
        goal = dataset.goal_state() if dataset is not None else None
        _POLICIES[key] = (policy, goal)
    return _POLICIES[key]


def run_trial(cfg: TrialConfig) -> dict[str, Any]:
    """One trial; returns `EpisodeResult.to_dict()` plus the trial's identity and start."""
    cell = _cell_for(cfg.hole)
    policy, goal = _policy_for(cfg)
    rng = np.random.default_rng([cfg.seed, cfg.trial])
    start = start_offset(rng, cfg.episode)
    cell.world.reseed([cfg.seed, cfg.trial, 1])
    w0 = time.monotonic()
    result = run_episode(cell, policy, goal, start, cfg.episode, seed=int(rng.integers(2**31)))
    out = result.to_dict()
    out.update(trial=cfg.trial, hole=cfg.hole.name, policy=cfg.policy, start_m=start.tolist(),
               wall_s=time.monotonic() - w0)
    return out


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The 95 % Wilson score interval of a binomial proportion."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def distance_per_step(trials: Sequence[dict[str, Any]], max_steps: int) -> np.ndarray:
    """(trials, max_steps + 1) distance to the hole after each step; a finished trial keeps
    its last distance (the inserted position, or where an error stopped it)."""
    out = np.full((len(trials), max_steps + 1), np.nan)
    for i, t in enumerate(trials):
        d = np.asarray(t["distances_m"], dtype=np.float64)
        if d.size == 0:
            continue
        n = min(d.size, max_steps + 1)
        out[i, :n] = d[:n]
        out[i, n:] = d[n - 1]
    return out


def summarise(trials: Sequence[dict[str, Any]], max_steps: int) -> dict[str, Any]:
    """Success rate (+ Wilson 95 %), steps, robot time, distance per step for one hole."""
    n = len(trials)
    wins = [t for t in trials if t["success"]]
    k = len(wins)
    lo, hi = wilson_interval(k, n)
    robot = np.array([t["robot_time_s"] for t in trials]) if trials else np.zeros(0)
    dist = distance_per_step(trials, max_steps)
    acts = sum(t["steps"] for t in trials)
    return {
        "trials": n, "successes": k, "success_rate": k / n if n else 0.0, "ci95": [lo, hi],
        "mean_steps_success": float(np.mean([t["steps"] for t in wins])) if wins else None,
        "mean_steps": float(np.mean([t["steps"] for t in trials])) if trials else None,
        "mean_presses": float(np.mean([t.get("presses", 0) for t in trials])) if trials else None,
        "robot_time_per_trial_s": float(robot.mean()) if n else None,
        "robot_time_per_success_s": float(robot.sum() / k) if k else None,
        "distance_per_step_mm": (np.nanmean(dist, axis=0) * 1e3).tolist() if n else [],
        "distance_per_step_std_mm": (np.nanstd(dist, axis=0) * 1e3).tolist() if n else [],
        "policy_time_per_act_ms": 1e3 * sum(t["policy_time_s"] for t in trials) / acts if acts else None,
        "errors": sum(1 for t in trials if t.get("error")),
        "wall_s": float(sum(t.get("wall_s", 0.0) for t in trials)),
    }


@dataclass(frozen=True)
class EvalConfig:
    """A whole evaluation.

    Attributes:
        policies: registry names to evaluate.
        trials: trials per hole and policy (paper: 100).
        seed: seeds every trial (and the adaptation and RL training).
        points: adaptation sizes K to evaluate (paper: 16; 2, 16, 32 for Fig. 5(e, f)).
        episode: the trial settings (max_steps is the paper's 6).
        spiral_max_steps: the spiral's step budget; None = enough presses to sweep the
            start disc (it needs many cheap presses, not 6 probes).
        limits: move limits of every policy.
        workers: executor processes.
        rl_updates: A2C updates when an RL policy must be trained.
        rl_members: models the RL policy is trained in, one actor each, when the evaluation
            adapts them; None: `skills.adaptation.POLICY_MEMBERS` (a given `model` is one).
        mpc_options: `MPCConfig`/`CEMConfig` overrides for the mpc policy, as (key, value)
            pairs (e.g. (("horizon", 6), ("rollout", "recurrent")) for the paper's planner).
        rl_presses: points of the RL actors' imagined path pressed after each move
            (`RLPolicy.alternatives`); None: `policies.rl.RL_PRESSES`; 0: the paper's policy.
    """

    policies: tuple[str, ...]
    trials: int = 100
    seed: int = 0
    points: tuple[int, ...] = (16,)
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
    spiral_max_steps: int | None = None
    limits: MoveLimits = field(default_factory=MoveLimits)
    workers: int = 2
    rl_updates: int | None = None
    rl_members: int | None = None
    mpc_options: tuple[tuple[str, Any], ...] = ()
    rl_presses: int | None = None

    def __post_init__(self) -> None:
        if self.rl_members is not None and self.rl_members < 1:
            raise ValueError(f"rl_members must be >= 1, got {self.rl_members}")
        if self.rl_presses is not None and self.rl_presses < 0:
            raise ValueError(f"rl_presses must be >= 0, got {self.rl_presses}")

    def presses(self, policy: str) -> int:
        """How many next-best points `policy` presses after a move (0: one move per probe)."""
        if policy == "mpc":
            from policies.mpc import MPCConfig

            return int(dict(self.mpc_options).get("presses", MPCConfig().presses))
        if policy == "rl":
            from policies.rl import RL_PRESSES

            return RL_PRESSES if self.rl_presses is None else self.rl_presses
        return 0

    def options_for(self, policy: str) -> tuple[tuple[str, Any], ...]:
        """The `make_policy` options of `policy`'s trials."""
        if policy == "mpc":
            return self.mpc_options
        if policy == "rl":
            return (("presses", self.presses("rl")),)
        return ()


def _episode_for(policy: str, cfg: EvalConfig) -> EpisodeConfig:
    if policy != "spiral":
        return cfg.episode
    if cfg.spiral_max_steps is not None:
        return replace(cfg.episode, max_steps=cfg.spiral_max_steps)
    from policies.baselines import SpiralPolicy

    reach = cfg.episode.start_radius_m + cfg.episode.start_jitter_m
    return replace(cfg.episode, max_steps=SpiralPolicy().steps_to_cover(reach))


def rl_policy_path(model_paths: Sequence[Path], dataset_path: Path, seed: int, updates: int | None,
                   progress: bool = False, sigma_rule: str = "dataset") -> Path:
    """Train (once; cached next to the first model) the RL policy: one actor per model.

    `sigma_rule`: the reward's (`policies.rl.RewardConfig`; by the models' placement:
    `skills.adaptation.RL_SIGMA_RULE`).
    """
    from policies.checkpoint import load_checkpoint
    from policies.rl import RewardConfig, RLConfig, train_ensemble

    cfg = RLConfig(reward=RewardConfig(sigma_rule=sigma_rule))
    if updates is not None:
        cfg = replace(cfg, updates=updates)
    first = Path(model_paths[0])
    names = [Path(m).name for m in model_paths]
    key = hashlib.sha256(json.dumps([asdict(cfg), names], sort_keys=True).encode()).hexdigest()[:10]
    path = first.with_name(f"{first.stem}.rl-s{seed}-x{len(names)}-{key}.pt")
    if path.exists():
        return path
    log.info("training the RL policy inside %s (%d members)", first, len(names))
    models = [load_checkpoint(m) for m in model_paths]
    result = train_ensemble(models, GridDataset.load(dataset_path), cfg, seed=seed, progress=progress)
    result.policy.meta["models"] = [str(m) for m in model_paths]
    result.policy.save(path)
    return path


def evaluate(
    holes: Sequence[HoleSpec], config: EvalConfig, model: Path | None = None, rl_policy: Path | None = None,
    progress: bool = False, base: Path | None = None,
) -> dict[str, Any]:
    """Run every (hole, K, policy) cell of the evaluation; the result is JSON-ready.

    Args:
        holes: the holes.
        config: the evaluation.
        model: one adapted checkpoint for every hole (its `<model>.npz` the dataset); None
            adapts each hole with K points, placed as each policy
            needs (`skills.adaptation.placement_for`; cached per hole and placement).
        rl_policy: a trained RL policy file to use instead of training one per model.
        progress: show progress bars.
        base: the pretrained checkpoint the adaptation starts from (default: the shipped one).
    """
    from skills.sampling import run_experiments

    results: list[dict[str, Any]] = []
    for hole in holes:
        for k in config.points:
            for name in config.policies:
                model_path: Path | None = None
                dataset_path: Path | None = None
                placement: str | None = None
                members: list[Path] = []
                if model is not None:
                    model_path = Path(model)
                    members = [model_path]
                elif name in MODEL_POLICIES:
                    from skills.adaptation import POLICY_MEMBERS, adapted_member_paths, placement_for

                    # Each controller gets the adaptation it is validated with (cached).
                    placement = placement_for(name, presses=config.presses(name) > 0)
                    n_members = POLICY_MEMBERS.get(name, 1)
                    if name == "rl" and config.rl_members is not None:
                        n_members = config.rl_members
                    members = adapted_member_paths(hole, points=k, base=base, seed=config.seed,
                                                   progress=progress, placement=placement,
                                                   members=n_members)
                    model_path = members[0]
                if model_path is not None:
                    dataset_path = model_path.with_suffix(".npz")
                if name in MODEL_POLICIES and (model_path is None or dataset_path is None):
                    raise ValueError(f"policy {name!r} needs an adapted model")
                rl_path = None
                if name == "rl":
                    assert model_path is not None and dataset_path is not None
                    from skills.adaptation import RL_SIGMA_RULE

                    rule = RL_SIGMA_RULE.get(placement or "grid", "dataset")
                    rl_path = rl_policy or rl_policy_path(members, dataset_path, config.seed,
                                                          config.rl_updates, progress=progress,
                                                          sigma_rule=rule)
                episode = _episode_for(name, config)
                trials = [
                    TrialConfig(hole=hole, policy=name, seed=config.seed, trial=i, episode=episode,
                                limits=config.limits,
                                model_path=str(model_path) if model_path and name in MODEL_POLICIES else None,
                                dataset_path=str(dataset_path) if dataset_path else None,
                                rl_path=str(rl_path) if rl_path else None,
                                options=config.options_for(name))
                    for i in range(config.trials)
                ]
                t0 = time.monotonic()
                out = list(run_experiments(run_trial, trials, workers=config.workers, progress=progress,
                                           desc=f"{hole.name} {name} K={k}"))
                summary = summarise(out, episode.max_steps)
                summary.update(hole=hole.name, policy=name, points=k, max_steps=episode.max_steps,
                               model=str(model_path) if model_path else None, placement=placement,
                               rl_policy=str(rl_path) if rl_path else None,
                               eval_wall_s=time.monotonic() - t0,
                               paper=_paper_figure(hole.name, name))
                log.info("%s %s K=%d: success %.2f", hole.name, name, k, summary["success_rate"])
                results.append({"summary": summary, "trials": out})
    cfg = _config_dict(config, holes, model, rl_policy)
    cfg["base"] = str(base) if base else "shipped"
    return {"config": cfg, "results": results}


def _paper_figure(hole: str, policy: str) -> float | None:
    row = PAPER_TABLE_I.get(hole)
    if row is None or policy not in ("mpc", "rl"):
        return None
    return row[0] if policy == "mpc" else row[1]


def _config_dict(config: EvalConfig, holes: Sequence[HoleSpec], model: Path | None,
                 rl_policy: Path | None) -> dict[str, Any]:
    d = asdict(config)
    d["holes"] = [h.name for h in holes]
    d["model"] = str(model) if model else None
    d["rl_policy"] = str(rl_policy) if rl_policy else None
    return json.loads(json.dumps(d, default=str))


def markdown_table(report: dict[str, Any]) -> str:
    """The per-hole table, beside the paper's Table I figures."""
    lines = [
        "| hole | policy | K | trials | success | 95 % CI | paper | mean steps (succ.) "
        "| presses / trial | robot s / trial | robot s / success | final dist. mm |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in report["results"]:
        s = r["summary"]
        paper = "" if s["paper"] is None else f"{s['paper']:.2f}"
        steps = "" if s["mean_steps_success"] is None else f"{s['mean_steps_success']:.2f}"
        per_succ = "" if s["robot_time_per_success_s"] is None else f"{s['robot_time_per_success_s']:.1f}"
        final = f"{s['distance_per_step_mm'][-1]:.2f}" if s["distance_per_step_mm"] else ""
        presses = "" if s.get("mean_presses") is None else f"{s['mean_presses']:.2f}"
        lines.append(
            f"| {s['hole']} | {s['policy']} | {s['points'] if s['policy'] in MODEL_POLICIES else '-'} "
            f"| {s['trials']} | {s['success_rate']:.2f} "
            f"| {s['ci95'][0]:.2f}-{s['ci95'][1]:.2f} | {paper} | {steps} | {presses} "
            f"| {s['robot_time_per_trial_s']:.1f} | {per_succ} | {final} |"
        )
    return "\n".join(lines) + "\n"


def plot_distance(report: dict[str, Any], out_dir: Path, stem: str) -> list[Path]:
    """One PNG per policy: mean distance to the hole per step, one line per (hole, K)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from policies.io import atomic_path

    paths = []
    by_policy: dict[str, list[dict[str, Any]]] = {}
    for r in report["results"]:
        by_policy.setdefault(r["summary"]["policy"], []).append(r["summary"])
    for policy, rows in by_policy.items():
        fig, ax = plt.subplots(figsize=(5, 3.5))
        many_k = len({s["points"] for s in rows}) > 1
        for s in rows:
            d = np.asarray(s["distance_per_step_mm"])
            sd = np.asarray(s["distance_per_step_std_mm"])
            steps = np.arange(len(d))
            label = f"{s['hole']}" + (f" K={s['points']} ({100 * s['points'] / 81:.0f} %)" if many_k else "")
            ax.plot(steps, d, marker="o", label=label)
            ax.fill_between(steps, np.maximum(d - sd, 0), d + sd, alpha=0.15)
        ax.set_xlabel("step")
        ax.set_ylabel("distance to hole (mm)")
        ax.set_title(f"{policy}: distance per step")
        ax.set_ylim(bottom=0)
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = out_dir / f"{stem}-{policy}-distance.png"
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=120)
        plt.close(fig)
        paths.append(path)
    return paths
