#!/usr/bin/env python3
"""Compare ways of fine-tuning the pretrained dynamics on K sampled points (issue 3, x-15).

With few points the whole-grid fine-tuning (`skills.adaptation.ADAPT_RECIPES['grid']`)
makes x-15's prediction worse than the pretrained model before tuning. This script measures the
variants tried against it, on the transfer study's held-out trajectories (20 per seed, the
paper's count) and on 200 more per seed (less noise), with the same spread points, seeds and
replay share as `pegskill experiment transfer`:

- `untuned`: the pretrained model as it is.
- `shipped`: the `grid` recipe (snapped trajectories, replay share 32 / (K + 32)).
- `l2sp`: the same plus `L2SP_WEIGHT * ||theta - theta_pretrained||^2` in the loss.
- `head_only`: the LSTM frozen, only the output layer tuned.
- `interp`: the weights halfway between `untuned` and `shipped`.
- `impute`: the grid completed first: each unsampled grid point gets the pretrained model's
  one-step prediction from its 3 nearest sampled points (inverse-distance weighted), then
  fine-tuning on the completed 81 points with the paper's (unsnapped) trajectories.
- `mix`: the shipped recipe with half of the new hole's share of each batch drawn from the
  completed grid (`impute`) instead of the sampled points (`MIX_SHARE`).

Usage (4 minutes for these 3 holes on 2 cores):
    python scripts/finetune_variants.py --holes x-15,round-15,ellipse-15 --points 8,16,32 \
        --json docs/results/dynamics/finetune_variants.json
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from devices.sim.holes import get_hole
from policies.checkpoint import load_checkpoint
from policies.data import GridDataset, TrajectoryConfig
from policies.dynamics import LSTMDynamics
from policies.io import atomic_write_text
from policies.metrics import eval_trajectories, evaluate, step_errors
from policies.predictors import ModelPredictor
from policies.training import train
from skills.adaptation import (
    ADAPT_RECIPES,
    SHIPPED_MODEL,
    ground_truth_grid,
    replay_grids,
    spread_indices,
)

#: The whole-grid recipe: these points spread over the grid, as the transfer study's.
GRID_ADAPT = ADAPT_RECIPES["grid"]
VARIANTS = ("untuned", "shipped", "l2sp", "head_only", "interp", "impute", "mix")
#: `mix`: the completed grid's share of the new hole's part of each batch.
MIX_SHARE = 0.5
L2SP_WEIGHT = 0.1


class AnchoredLSTM(LSTMDynamics):
    """`LSTMDynamics` whose training loss adds an L2 pull towards the pretrained weights."""

    def __init__(self, base: LSTMDynamics, weight: float) -> None:
        super().__init__(base.config)
        self.load_state_dict(base.state_dict())
        self.anchor = [p.detach().clone() for p in self.parameters()]
        self.weight = weight

    def loss(self, states: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        loss, metrics = super().loss(states, actions)
        pull = sum(((p - a) ** 2).sum() for p, a in zip(self.parameters(), self.anchor, strict=True))
        return loss + self.weight * pull, metrics


def copy_of(base: LSTMDynamics) -> LSTMDynamics:
    m = LSTMDynamics(base.config)
    m.load_state_dict(base.state_dict())
    return m


def impute(base: LSTMDynamics, sub: GridDataset, full: GridDataset, neighbours: int = 3) -> GridDataset:
    """`full`'s grid with the sampled states where measured and predicted ones elsewhere."""
    have = {tuple(g): i for i, g in enumerate(sub.grid_index)}
    states = np.array(full.states, dtype=np.float64)
    for i, (off, gi) in enumerate(zip(full.offsets_m, full.grid_index, strict=True)):
        if tuple(gi) in have:
            states[i] = sub.states[have[tuple(gi)]]
            continue
        d = np.linalg.norm(sub.offsets_m - off, axis=1)
        near = np.argsort(d)[:neighbours]
        moves = torch.as_tensor((off - sub.offsets_m[near])[:, None, :], dtype=torch.float32)
        with torch.no_grad():
            pred = base.predict_from(torch.as_tensor(sub.states[near], dtype=torch.float32), moves)
        w = 1.0 / d[near]
        states[i] = (w[:, None] * pred[:, 0].double().numpy()).sum(0) / w.sum()
    return GridDataset(full.offsets_m, states, full.tcp_poses, full.inserted, full.grid_index, dict(sub.meta))


def tuned(variant: str, base: LSTMDynamics, sub: GridDataset, gt: GridDataset, seed: int,
          replay: list[GridDataset]) -> LSTMDynamics:
    if variant == "untuned":
        return base
    cfg = replace(GRID_ADAPT.train, seed=seed)
    share = GRID_ADAPT.share_for(len(sub))
    data = sub
    if variant == "impute":
        data = impute(base, sub, gt)
        cfg = replace(cfg, trajectories=TrajectoryConfig())
    model = AnchoredLSTM(base, L2SP_WEIGHT) if variant == "l2sp" else copy_of(base)
    if variant == "head_only":
        for p in model.lstm.parameters():
            p.requires_grad_(False)
    weights = [1.0 - share] + [share / len(replay)] * len(replay)
    sets = [data, *replay]
    if variant == "mix":
        sets = [sub, impute(base, sub, gt), *replay]
        weights = [(1.0 - share) * (1.0 - MIX_SHARE), (1.0 - share) * MIX_SHARE] + weights[1:]
    train(model, sets, cfg, weights=weights)
    if variant == "interp":
        sd0, sd1 = base.state_dict(), model.state_dict()
        model.load_state_dict({k: 0.5 * (sd0[k] + sd1[k]) if sd0[k].is_floating_point() else sd0[k]
                               for k in sd0})
    return model


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--holes", default="x-15,round-15,ellipse-15")
    ap.add_argument("--points", default="8,16,32", help="K values, comma-separated")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--json", type=Path, help="results file to write")
    args = ap.parse_args(argv)
    torch.set_num_threads(2)
    variants = args.variants.split(",")
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        print(f"--variants: unknown {', '.join(unknown)}; known: {', '.join(VARIANTS)}", file=sys.stderr)
        return 2
    base = load_checkpoint(SHIPPED_MODEL)
    replay = replay_grids(None)
    rows: list[dict[str, Any]] = []
    for name in args.holes.split(","):
        gt = ground_truth_grid(get_hole(name))
        for k in (int(x) for x in args.points.split(",")):
            for seed in range(args.seeds):
                sub = gt.subset(spread_indices(k, GRID_ADAPT.grid, seed))
                study = eval_trajectories(gt, 20, seed=seed)  # the transfer study's held-out set
                more = eval_trajectories(gt, 200, seed=seed + 7)
                # Steps whose next position's nearest grid point is one of the sampled ones.
                sampled = np.isin(more.point_index[:, 1:], spread_indices(k, GRID_ADAPT.grid, seed))
                for v in variants:
                    m = tuned(v, base, sub, gt, seed, replay)
                    errs = step_errors(ModelPredictor(m).predict(more.states[:, :-1], more.actions_m),
                                       more.states[:, 1:])
                    rows.append({"hole": name, "points": k, "seed": seed, "variant": v,
                                 "err_20": evaluate([ModelPredictor(m)], study)["model"]["paper_err"],
                                 "err_200": float(errs.mean()),
                                 "err_200_sampled_targets": float(errs[sampled].mean()),
                                 "err_200_other_targets": float(errs[~sampled].mean())})
            cells = []
            for v in variants:
                mine = [r for r in rows if r["hole"] == name and r["points"] == k and r["variant"] == v]
                e20, e200 = (np.mean([r[key] for r in mine]) for key in ("err_20", "err_200"))
                cells.append(f"{v} {e20:.0f}/{e200:.0f}")
            print(f"{name:11s} K={k:2d}  " + "  ".join(cells), flush=True)
    if args.json:
        atomic_write_text(args.json, json.dumps({"l2sp_weight": L2SP_WEIGHT, "mix_share": MIX_SHARE,
                                                 "seeds": args.seeds,
                                                 "metric": "paper error, 20 / 200 held-out trajectories",
                                                 "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
