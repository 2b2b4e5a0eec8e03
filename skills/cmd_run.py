"""`pegskill run`: tick a tree on a cell (the sim by default) and summarise the run.

    pegskill run                                  # trees/insertion.yaml on round-15, MPC
    pegskill run --hole x-15 --policy rl --seed 3 --json out.json
    pegskill run trees/assembly_cell.yaml --align known
    pegskill run --cell cell.yaml --hole-file my_part.yaml

Before the first tick: the tree is loaded and checked (exit 2 on a bad tree), the holes it
names are looked up, the dynamics model is adapted to each hole it has not seen (16 points
in the sim, with a progress bar, cached per hole by `skills.adaptation.adapted_model_path`),
and the cell is opened. The tree then ticks at `--tick-hz` with one status line printed
whenever the running node or its message changes; the run ends with a summary (result,
steps, simulated time, offsets, device backends) and a PNG of each episode's probe path
over the hole outline. Exit 0 on SUCCESS, 1 on FAILURE, 2 on bad input.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import py_trees
import yaml

from behaviours.episode import Episode
from behaviours.insertion import HoleSite, PolicyStep
from behaviours.jobs import SetupError
from behaviours.mocks import Mock
from behaviours.motion import Grasp
from behaviours.runtime import Runtime
from devices.errors import ConfigError, DeviceError
from devices.interfaces import Cell, Pose
from devices.probing import UPRIGHT, ProbeConfig
from policies.state import FORCE, N_POSES
from skills.summary import RunSummary, episode_summary, plot_paths

if TYPE_CHECKING:
    from devices.sim.holes import HoleSpec

log = logging.getLogger(__name__)

TREES_DIR = Path(__file__).resolve().parent.parent / "trees"
DEFAULT_TREE = TREES_DIR / "insertion.yaml"
SHIPPED_DIR = Path(__file__).resolve().parent.parent / "policies" / "shipped"
MODEL_POLICIES = {"mpc", "rl", "nn"}
POLICIES = ("mpc", "rl", "spiral", "random", "nn")
DONE = (py_trees.common.Status.SUCCESS, py_trees.common.Status.FAILURE)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `run`."""
    p = subparsers.add_parser(
        "run",
        help="tick a behaviour tree on the sim (default) or a real cell",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Exit status: 0 SUCCESS, 1 FAILURE, 2 bad input. Tree format: docs/trees.md.",
    )
    p.add_argument(
        "tree",
        nargs="?",
        type=Path,
        default=DEFAULT_TREE,
        help="tree file (default: the shipped trees/insertion.yaml)",
    )
    p.add_argument("--cell", default="sim", metavar="sim|CELL.yaml", help="the cell (default: sim)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--hole", metavar="NAME", help="the tree's `hole` parameter (see `pegskill holes`)")
    g.add_argument("--hole-file", type=Path, metavar="F", help="a custom hole file (YAML)")
    p.add_argument("--policy", choices=POLICIES, help="the tree's `policy` parameter")
    p.add_argument("--seed", type=int, default=0, help="seeds the sim, the alignment error, the policies")
    p.add_argument("--gui", action="store_true", help="open the pybullet GUI")
    p.add_argument("--json", type=Path, metavar="OUT", help="write the summary as JSON")
    p.add_argument(
        "--png",
        type=Path,
        metavar="OUT",
        help="where to write the path plot (default: runs/run-<tree>-s<seed>.png)",
    )
    p.add_argument(
        "--align",
        choices=("camera", "known"),
        default="camera",
        help="rough alignment: the wrist camera (RoughAlign) or the known hole site plus a "
        "2 +/- 0.5 mm error (KnownHoleAlign)",
    )
    p.add_argument(
        "--mock",
        action="append",
        default=[],
        metavar="NODE=TYPE",
        help="replace node NODE (name or path) by node type TYPE, e.g. align=KnownHoleAlign",
    )
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="set a tree parameter (VALUE is read as YAML)",
    )
    p.add_argument(
        "--placement-m",
        type=float,
        default=0.0,
        metavar="M",
        help="sim: shift the board by a seeded random xy offset up to M metres",
    )
    p.add_argument("--points", type=int, default=16, help="points sampled to adapt to an unseen hole")
    p.add_argument("--tick-hz", type=float, default=50.0, help="tick rate (default 50)")
    p.add_argument("--timeout-s", type=float, default=900.0, help="stop the run after this long (wall)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--quiet", action="store_true", help="no status lines or progress bars")
    p.set_defaults(func=run)


# ------------------------------------------------------------------ preparing


@dataclass
class Prepared:
    """A loaded tree, its holes and the runtime, before the cell opens."""

    root: py_trees.behaviour.Behaviour
    params: dict[str, Any]
    holes: list[Any]
    policies: set[str]
    assembly: bool
    runtime: Runtime
    mocks: dict[str, str] = field(default_factory=dict)


def _parse_kv(items: Sequence[str], what: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--{what} {item!r}: write KEY=VALUE")
        out[key.strip()] = yaml.safe_load(value) if what == "param" else value.strip()
    return out


def _hole_spec(name: str, custom: dict[str, Any]) -> Any:
    if name in custom:
        return custom[name]
    from devices.sim.holes import get_hole

    try:
        return get_hole(name)
    except (KeyError, LookupError) as e:
        raise ConfigError(f"unknown hole {name!r} (see `pegskill holes`): {e}") from None


def load_tree(args: argparse.Namespace) -> Prepared:
    """Load and check the tree with the command line's parameters and mocks."""
    import trees

    custom: dict[str, Any] = {}
    params = _parse_kv(args.param, "param")
    if args.hole_file is not None:
        from devices.sim.holes import load_hole_file

        spec = load_hole_file(args.hole_file)
        custom[spec.name] = spec
        params["hole"] = spec.name
    elif args.hole:
        params["hole"] = args.hole
    if args.policy:
        params["policy"] = args.policy
    mocks: dict[str, str] = _parse_kv(args.mock, "mock")
    if args.align == "known":
        mocks.setdefault("align", "KnownHoleAlign")
    lib = trees.load_library(args.tree)
    main = lib.trees[lib.main]
    for key in ("hole", "policy"):
        if key in params and key not in main.params:
            flag = "--hole/--hole-file" if key == "hole" else "--policy"
            raise ConfigError(
                f"{args.tree}: tree {lib.main!r} has no parameter {key!r} for {flag}; "
                f"its parameters: {', '.join(main.params) or 'none'} (use --param KEY=VALUE)"
            )
    has_align = any(
        n.name == "align"
        for t in [*lib.trees.values(), *trees.default_registry().templates.values()]
        for n in _walk(t.root)
    )
    if args.align == "known" and not has_align:
        mocks.pop("align", None)
    root = trees.Builder(lib, trees.default_registry(), mocks).build_tree(lib.main, params)
    names, policies, assembly = [], set(), False
    for node in root.iterate():
        if isinstance(node, HoleSite):
            hole = node._literals.get("hole")
            if hole is None:
                raise ConfigError(
                    f"{args.tree}: node {node.name}: the hole must be a literal or a tree "
                    "parameter for the runner to set up the cell"
                )
            if hole not in names:
                names.append(hole)
        elif isinstance(node, PolicyStep):
            policies.add(str(node._literals.get("policy", "mpc")))
        elif isinstance(node, Grasp):
            assembly = True
    if not names:
        raise ConfigError(f"{args.tree}: the tree inserts into no hole (no HoleSite / Insertion node)")
    holes = [_hole_spec(n, custom) for n in names]
    runtime = Runtime(holes={h.name: h for h in holes}, seed=args.seed, probe=ProbeConfig())
    return Prepared(root, params, holes, policies, assembly, runtime, mocks)


def _walk(node: Any) -> list[Any]:
    out = [node]
    for c in node.children:
        out.extend(_walk(c))
    return out


def attach_models(prep: Prepared, args: argparse.Namespace) -> None:
    """Fill the runtime with a dynamics model and a dataset per hole (adapting unseen holes)."""
    from devices.sim.holes import TRAIN_HOLES
    from policies.data import GridDataset

    if not prep.policies & MODEL_POLICIES:
        return
    shipped = SHIPPED_DIR / "pretrained.pt"
    if not shipped.is_file():
        raise ConfigError(
            f"{shipped}: no shipped dynamics model for policy {sorted(prep.policies & MODEL_POLICIES)}; "
            "train one with `pegskill pretrain`, or run with --policy spiral"
        )
    for hole in prep.holes:
        grid = SHIPPED_DIR / "grids" / f"{hole.name}.npz"
        if hole.name in TRAIN_HOLES and grid.is_file():
            prep.runtime.model_paths[hole.name] = shipped
            prep.runtime.datasets[hole.name] = GridDataset.load(grid)
            continue
        from skills.adaptation import adapted_model_path, placement_for

        # One adaptation per placement the tree's controllers need; the hole's own model
        # (the dynamics prediction, the goal state) is the `disc` one when there is one.
        by_placement = {placement_for(p) for p in prep.policies & MODEL_POLICIES}
        primary = "disc" if "disc" in by_placement else sorted(by_placement)[0]
        for placement in sorted(by_placement, key=lambda q: q != primary):
            if not args.quiet:
                print(f"adapting the dynamics to {hole.name} ({args.points} points within the "
                      f"{'start disc' if placement == 'disc' else 'grid'}, cached)...", file=sys.stderr)
            path = adapted_model_path(hole, points=args.points, seed=args.seed, progress=not args.quiet,
                                      placement=placement)
            data = path.with_suffix(".npz")
            dataset = GridDataset.load(data) if data.is_file() else None
            if "rl" in prep.policies and placement_for("rl") == placement:
                prep.runtime.policy_files[("rl", hole.name)] = _rl_policy_file(hole, args, placement)
            if placement == primary:
                prep.runtime.model_paths[hole.name] = path
                if dataset is not None:
                    prep.runtime.datasets[hole.name] = dataset
                continue
            for name in sorted(prep.policies & MODEL_POLICIES):
                if placement_for(name) == placement:
                    prep.runtime.policy_model_paths[(name, hole.name)] = path
                    if dataset is not None:
                        prep.runtime.policy_datasets[(name, hole.name)] = dataset


def _rl_policy_file(hole: HoleSpec, args: argparse.Namespace, placement: str) -> Path:
    """The hole's RL policy as `pegskill evaluate` trains it: one actor per member model (cached)."""
    from skills.adaptation import POLICY_MEMBERS, RL_SIGMA_RULE, adapted_member_paths
    from skills.evaluate import rl_policy_path

    members = POLICY_MEMBERS["rl"]
    if not args.quiet:
        print(f"training the RL policy in {members} models of {hole.name} (cached)...", file=sys.stderr)
    paths = adapted_member_paths(hole, points=args.points, seed=args.seed, progress=not args.quiet,
                                 placement=placement, members=members)
    return rl_policy_path(paths, paths[0].with_suffix(".npz"), args.seed, None, progress=not args.quiet,
                          sigma_rule=RL_SIGMA_RULE[placement])


def open_run_cell(prep: Prepared, args: argparse.Namespace) -> Cell:
    """Open the cell; for the sim, lay out the board (and the tray pegs of an assembly)."""
    from devices.cell import load_cell_config, open_cell

    options: dict[str, Any] = {}
    if args.cell == "sim":
        options = {"gui": args.gui, "random_offset_m": args.placement_m, "hold_peg": not prep.assembly}
        if prep.assembly:
            options["tray_xy_m"] = (0.45 + 0.04, -0.09)
        return open_cell("sim", holes=prep.holes, seed=args.seed, **options)
    cfg = load_cell_config(args.cell)
    cell = open_cell(cfg, holes=prep.holes, seed=args.seed)
    if getattr(cell, "workspace", None) is None:
        cell.workspace = cfg.workspace.workspace()  # type: ignore[attr-defined]
    if cfg.board is not None:
        (x, y), z = cfg.board.hole_xy_m, cfg.board.surface_z_m
        for hole in prep.holes:
            prep.runtime.hole_sites.setdefault(hole.name, ((float(x), float(y)), float(z)))
    return cell


def layout_sim(prep: Prepared, cell: Cell) -> None:
    """Hole sites, named poses and tray pegs from the sim world."""
    world = getattr(cell, "world", None)
    if world is None:
        return
    nominal = np.asarray(world.options.board_origin_m[:2]) - np.asarray(world.board_origin_m[:2])
    up = tuple(UPRIGHT.as_rotvec())
    z = float(world.surface_z_m)
    for spec, centre in zip(world.hole_specs, world.hole_centres_m, strict=True):
        expected = np.asarray(centre) + nominal
        prep.runtime.hole_sites[spec.name] = ((float(expected[0]), float(expected[1])), z)
        prep.runtime.named_poses[spec.name] = Pose((float(expected[0]), float(expected[1]), z), up)
    c0 = prep.runtime.hole_sites[world.hole_specs[0].name][0]
    prep.runtime.named_poses["home"] = Pose((c0[0], c0[1], z + 0.10), up)
    if prep.assembly:
        tx, ty = world.options.tray_xy_m
        for i, spec in enumerate(world.hole_specs):
            xy = (tx - 0.03 + 0.06 * i, ty)
            world.add_loose_peg(spec, xy)
            prep.runtime.named_poses[f"tray/{spec.name}"] = Pose((xy[0], xy[1], z + 1e-4), up)


# ------------------------------------------------------------------ ticking


def _path(node: py_trees.behaviour.Behaviour) -> str:
    parts = []
    n: Any = node
    while n is not None:
        parts.append(n.name)
        n = n.parent
    return "/".join(reversed(parts[:-1])) or node.name


def _running_leaf(root: py_trees.behaviour.Behaviour) -> py_trees.behaviour.Behaviour | None:
    leaf = None
    for node in root.iterate():
        if (
            node.status == py_trees.common.Status.RUNNING
            and not node.children
            and not hasattr(node, "decorated")
        ):
            if type(node).__name__ in ("ForceGuard", "WorkspaceGuard"):
                continue
            leaf = node
    return leaf


def _failure_message(root: py_trees.behaviour.Behaviour) -> str:
    msg = ""
    for node in root.iterate():
        if (
            node.status == py_trees.common.Status.FAILURE
            and not node.children
            and not isinstance(node, Mock)
            and node.feedback_message
        ):
            msg = f"{_path(node)}: {node.feedback_message}"
    return msg


@dataclass
class TickStats:
    """Tick timing of a run (and a device error that ended it, if one escaped a behaviour)."""

    ticks: int = 0
    total_s: float = 0.0
    max_s: float = 0.0
    wall_s: float = 0.0
    error: str = ""


def _stop_quietly(root: py_trees.behaviour.Behaviour) -> None:
    try:
        root.stop(py_trees.common.Status.INVALID)
    except DeviceError as e:
        log.error("stopping the tree after a device error: %s", e)


def tick_until_done(
    tree: py_trees.trees.BehaviourTree, tick_hz: float, timeout_s: float, quiet: bool, clock: Any = None
) -> tuple[str, TickStats]:
    """Tick until the root finishes; print a status line whenever the running node changes."""
    root = tree.root
    period = 1.0 / tick_hz
    stats = TickStats()
    start = time.monotonic()
    deadline = start
    last = ""
    result = "INTERRUPTED"
    switch = sys.getswitchinterval()
    # Device workers run Python loops (the sim); a short GIL switch interval lets the tick
    # thread in on time.
    sys.setswitchinterval(min(switch, 0.0005))
    try:
        while True:
            t0 = time.monotonic()
            try:
                tree.tick()
            except DeviceError as e:  # a behaviour let a device error out: end the run cleanly
                log.error("device error during a tick: %s", e)
                _stop_quietly(root)
                stats.error = f"{type(e).__name__}: {e}"
                result = "FAILURE"
                break
            dt = time.monotonic() - t0
            stats.ticks += 1
            stats.total_s += dt
            stats.max_s = max(stats.max_s, dt)
            if not quiet:
                leaf = _running_leaf(root)
                line = f"{_path(leaf)}: {leaf.feedback_message}" if leaf is not None else ""
                if root.status in DONE:
                    line = root.status.value
                if line and line != last:
                    sim = f" sim {clock():6.1f}s" if clock is not None else ""
                    print(f"[{time.monotonic() - start:6.1f}s{sim}] {line}", flush=True)
                    last = line
            if root.status in DONE:
                result = root.status.value
                break
            if time.monotonic() - start > timeout_s:
                root.stop(py_trees.common.Status.INVALID)
                result = "TIMEOUT"
                break
            # Absolute deadlines: a late wake-up shortens the next sleep instead of adding up.
            deadline = max(deadline + period, time.monotonic() - period)
            time.sleep(max(0.0, deadline - time.monotonic()))
    except KeyboardInterrupt:
        root.stop(py_trees.common.Status.INVALID)
        raise
    finally:
        sys.setswitchinterval(switch)
        stats.wall_s = time.monotonic() - start
    return result, stats


def _wait_for_retreats(root: py_trees.behaviour.Behaviour) -> None:
    for node in root.iterate():
        fut = getattr(node, "retreat", None)
        if fut is not None:
            try:
                fut.result(timeout=15.0)
            except Exception as e:  # logged by the guard
                log.debug("retreat: %s", e)


def pegs_in_holes(world: Any) -> dict[str, bool]:
    """Sim: for each hole, whether a released peg sits in it (centre within 3 mm, sunk >= 1 mm)."""
    import pybullet as p

    out = {s.name: False for s in world.hole_specs}
    half = float(world.options.peg_length_m) / 2
    with world.lock:
        for body in world.loose_pegs():
            pos, _ = p.getBasePositionAndOrientation(body, physicsClientId=world.client)
            x, y, z = (float(v) / float(world.scale) for v in pos)
            for spec, (cx, cy) in zip(world.hole_specs, world.hole_centres_m, strict=True):
                if math.hypot(x - cx, y - cy) < 0.003 and z < world.surface_z_m + half - 0.001:
                    out[spec.name] = True
    return out


def probe_peak_force(episode: Episode) -> float:
    """The largest |F| among the recorded wrenches of an episode's probes (all poses), N."""
    forces = episode.states_array()[:, FORCE].reshape(-1, N_POSES, 3)
    return float(np.linalg.norm(forces, axis=-1).max())


def summarise(
    prep: Prepared, cell: Cell, result: str, stats: TickStats, args: argparse.Namespace, tree_name: str
) -> RunSummary:
    """Collect the episodes from the blackboard and build the summary (and the PNG)."""
    world = getattr(cell, "world", None)
    storage = py_trees.blackboard.Blackboard.storage
    episodes = [(k, v) for k, v in sorted(storage.items()) if isinstance(v, Episode)]
    peaks = [float(v) for k, v in storage.items() if k.endswith("peak_force_n") and isinstance(v, float)]
    # A force guard reads the sensor once per tick and misses the probes' presses, which stop
    # at f_max within milliseconds; their recorded wrenches are the contact peaks.
    peaks += [probe_peak_force(ep) for _, ep in episodes if ep.steps]
    plotted = []
    summaries = []
    for key, ep in episodes:
        truth = outline = None
        if world is not None:
            from devices.sim.world import hole_outline_in_base

            names = [s.name for s in world.hole_specs]
            if ep.hole in names:
                i = names.index(ep.hole)
                truth = tuple(world.hole_centres_m[i])
                outline = hole_outline_in_base(world, i)
        s = episode_summary(key, ep, truth)
        summaries.append(s)
        plotted.append((s, outline))
    summary = RunSummary(
        result=result,
        tree=f"{args.tree}:{tree_name}",
        steps=sum(s.steps for s in summaries),
        sim_time_s=float(world.sim_time_s) if world is not None else None,
        wall_time_s=stats.wall_s,
        ticks=stats.ticks,
        tick_rate_hz=stats.ticks / stats.wall_s if stats.wall_s > 0 else 0.0,
        tick_ms_mean=1e3 * stats.total_s / max(1, stats.ticks),
        tick_ms_max=1e3 * stats.max_s,
        peak_force_n=max(peaks) if peaks else None,
        backends=dict(cell.backends),
        episodes=summaries,
        message=(stats.error or _failure_message(prep.root)) if result != "SUCCESS" else "",
        params={k: v for k, v in prep.params.items()},
    )
    if world is not None and prep.assembly:
        summary.pegs_in_holes = pegs_in_holes(world)
    if summaries:
        png = args.png or Path("runs") / f"run-{Path(args.tree).stem}-s{args.seed}.png"
        plot_paths(png, plotted, f"{summary.tree}: {result}")
        summary.png = str(png)
    return summary


def run(args: argparse.Namespace) -> int:
    """Load, prepare, open, tick, summarise."""
    import torch

    torch.set_num_threads(max(1, args.threads))
    if args.tick_hz <= 0 or not math.isfinite(args.tick_hz):
        raise ConfigError(f"--tick-hz must be > 0, got {args.tick_hz}")
    # One run per blackboard: the summary collects every episode on it.
    py_trees.blackboard.Blackboard.clear()
    prep = load_tree(args)
    attach_models(prep, args)
    try:
        cell = open_run_cell(prep, args)
    except DeviceError as e:
        print(f"pegskill run: device error: {e}", file=sys.stderr)
        return 1
    try:
        layout_sim(prep, cell)
        tree = py_trees.trees.BehaviourTree(prep.root)
        try:
            tree.setup(timeout=30.0, cell=cell, runtime=prep.runtime)
        except SetupError as e:
            raise ConfigError(str(e)) from e
        world = getattr(cell, "world", None)
        clock = (lambda: float(world.sim_time_s)) if world is not None else None
        result, stats = tick_until_done(tree, args.tick_hz, args.timeout_s, args.quiet, clock)
        _wait_for_retreats(prep.root)
        summary = summarise(prep, cell, result, stats, args, prep.root.name)
    finally:
        try:
            cell.close()
        except DeviceError as e:  # closing after a fault must not hide the run's result
            log.error("closing the cell: %s", e)
    for line in summary.lines():
        print(line)
    if args.json is not None:
        summary.write_json(args.json)
    return 0 if result == "SUCCESS" else 1
