"""One closed-loop insertion trial on a cell: probe, success?, policy.act, move; repeat.

The trial starts at an offset from the hole (the rough-alignment error), then for up to
`max_steps` moves: measure the state (the 5-pose probe; a single upright press for
policies that need no state, such as the spiral), stop when the upright probe went in,
else ask the policy for the next move. The success check is the upright press alone, made
before the other four poses, so a probe that finds the peg in costs one press, not five.
A policy with alternatives (MPC's and RL's next-best points, `Policy.alternatives`) gets
its move's point and those pressed upright, about 0.45 s each, before the next probe, in
the order `Policy.press_points` gives (the move's point first for MPC; where RL ranks it
for RL, or left to the next probe's upright pose); the policy is told which points earlier
rounds pressed without going in, so it does not offer them again. It records the
positions, states, moves and the simulated robot time (the sim's clock advances with every
motion at the probe's speeds).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from devices.errors import DeviceError
from devices.interfaces import Cell, Pose
from devices.movel import speed_for_rotation
from devices.probing import N_POSES, UPRIGHT, ProbeConfig, multipose_probe
from policies.policy import Policy
from policies.state import STATE_DIM, state_from_wrenches

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EpisodeConfig:
    """One trial's settings.

    Attributes:
        max_steps: most moves per trial (paper: 6).
        start_radius_m: mean distance of the start from the hole centre (paper's rough
            alignment error: 2 mm).
        start_jitter_m: the start distance is uniform in radius +/- this (0.5 mm).
        probe: the multi-pose probe's parameters.
        hole_index: which hole of the cell's board the trial is on.
    """

    max_steps: int = 6
    start_radius_m: float = 0.002
    start_jitter_m: float = 0.0005
    probe: ProbeConfig = field(default_factory=ProbeConfig)
    hole_index: int = 0


@dataclass
class EpisodeResult:
    """What one trial did.

    Attributes:
        success: the peg went in within the step budget.
        steps: moves made (the number of policy actions executed).
        offsets_m: (n, 2) peg position relative to the hole centre at each probe.
        states: (n, 30) measured states (zeros for upright-only probes).
        actions_m: (n - 1, 2) moves executed.
        inserted: (n,) the upright probe went in at that probe.
        robot_time_s: simulated (or, on hardware, wall) robot time from the first probe to
            the end of the last.
        policy_time_s: wall time spent in `policy.act` (and `policy.alternatives`).
        presses: upright presses made between probes at the points a move reached or the
            policy's alternatives (`Policy.alternatives`); the probes are not counted.
        error: a device error that ended the trial early, else None.
    """

    success: bool
    steps: int
    offsets_m: NDArray[np.float64]
    states: NDArray[np.float64]
    actions_m: NDArray[np.float64]
    inserted: NDArray[np.bool_]
    robot_time_s: float
    policy_time_s: float
    presses: int = 0
    error: str | None = None

    @property
    def distances_m(self) -> NDArray[np.float64]:
        """(n,) distance to the hole centre at each probe."""
        return np.linalg.norm(self.offsets_m, axis=1)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (lists of floats)."""
        return {
            "success": self.success, "steps": self.steps,
            "offsets_m": self.offsets_m.tolist(), "actions_m": self.actions_m.tolist(),
            "inserted": self.inserted.tolist(), "distances_m": self.distances_m.tolist(),
            "robot_time_s": self.robot_time_s, "policy_time_s": self.policy_time_s,
            "presses": self.presses, "error": self.error,
        }


def start_offset(rng: np.random.Generator, config: EpisodeConfig) -> NDArray[np.float64]:
    """A random start: distance radius +/- jitter (uniform), direction uniform."""
    lo = config.start_radius_m - config.start_jitter_m
    r = rng.uniform(lo, config.start_radius_m + config.start_jitter_m)
    theta = rng.uniform(0.0, 2.0 * math.pi)
    return np.array([r * math.cos(theta), r * math.sin(theta)])


def _clock(cell: Cell) -> float:
    world = getattr(cell, "world", None)
    return float(world.sim_time_s) if world is not None else time.monotonic()


def _settle(cell: Cell) -> None:
    """In the sim, start a measurement from rest (peg at the TCP, board settled)."""
    world = getattr(cell, "world", None)
    reset = getattr(world, "reset_for_probe", None)
    if reset is not None:
        reset()


def run_episode(
    cell: Cell,
    policy: Policy,
    goal_state: NDArray[np.float64] | None,
    start_offset_m: NDArray[np.float64],
    config: EpisodeConfig,
    seed: int,
    hole_centre_m: tuple[float, float] | None = None,
    surface_z_m: float | None = None,
    peg_radius_m: float | None = None,
) -> EpisodeResult:
    """Run one closed-loop trial.

    Args:
        cell: the devices (a sim cell supplies the hole centre, surface and peg radius).
        policy: the controller; `reset(goal_state, seed)` is called first.
        goal_state: F_g for the policy (None for policies that need none).
        start_offset_m: (2,) start relative to the hole centre.
        config: the trial's settings.
        seed: the policy's episode seed.
        hole_centre_m, surface_z_m, peg_radius_m: override what the sim world says (needed
            on a real cell).

    Returns:
        The trial's record; device errors end the trial as a failure with `error` set.
    """
    world = getattr(cell, "world", None)
    if hole_centre_m is None or surface_z_m is None or peg_radius_m is None:
        if world is None:
            raise ValueError("run_episode on a cell without a sim world needs the hole centre, "
                             "surface height and peg radius")
        hole_centre_m = hole_centre_m or tuple(world.hole_centres_m[config.hole_index])
        surface_z_m = world.surface_z_m if surface_z_m is None else surface_z_m
        if peg_radius_m is None:
            peg_radius_m = world.hole_specs[config.hole_index].peg_radius_m
    peg_outline = None
    material = "rigid"  # unknown board: the slower, stiff-contact descent
    if world is not None:
        spec = world.hole_specs[config.hole_index]
        peg_outline = getattr(spec, "peg_vertices_m", None)
        material = str(getattr(spec, "material", material))
    centre = np.asarray(hole_centre_m, dtype=np.float64)
    needs_state = bool(getattr(policy, "needs_state", True))
    policy.reset(goal_state, seed)

    pos = np.asarray(start_offset_m, dtype=np.float64).reshape(2).copy()
    # Get above the start first: the trial's clock starts at the first probe.
    start_xyz = (float(centre[0] + pos[0]), float(centre[1] + pos[1]),
                 float(surface_z_m) + config.probe.approach_gap_m + 0.005)
    offsets: list[NDArray[np.float64]] = []
    states: list[NDArray[np.float64]] = []
    inserted: list[bool] = []
    actions: list[NDArray[np.float64]] = []
    policy_s = 0.0
    presses = 0
    missed: list[NDArray[np.float64]] = []  # points pressed upright that did not go in
    error: str | None = None
    success = False
    t0 = _clock(cell)
    try:
        start = Pose(start_xyz, tuple(UPRIGHT.as_rotvec()))
        turn = (cell.arm.tcp_pose().rotation().inv() * UPRIGHT).magnitude()
        cell.arm.move_linear(start, speed_for_rotation(turn, config.probe.transit_speed_mps,
                                                       config.probe.rotation_speed_rps),
                             config.probe.accel_mps2, timeout_s=10.0)
        t0 = _clock(cell)

        def press(offset: NDArray[np.float64]) -> bool:
            """An upright press alone at `offset` from the hole: did the peg go in?"""
            _settle(cell)
            xy = (float(centre[0] + offset[0]), float(centre[1] + offset[1]))
            return multipose_probe(cell.arm, cell.ft_sensor, xy, float(surface_z_m), config.probe,
                                   float(peg_radius_m), peg_outline, poses=1,
                                   stop_when_inserted=True, material=material).inserted

        pressed = False  # the current point had its upright press after the last move
        for t in range(config.max_steps + 1):
            full = needs_state and t < config.max_steps
            if pressed and not full:
                # The last move's press was the final check: record it as that check.
                offsets.append(pos.copy())
                states.append(np.zeros(STATE_DIM))
                inserted.append(False)
                break
            xy = (float(centre[0] + pos[0]), float(centre[1] + pos[1]))
            # The upright press alone tells success; the 4 tilted poses (most of a probe's
            # robot time) are only spent when the peg is not in and the policy needs the state.
            _settle(cell)  # as grid sampling does before every probe
            probe = multipose_probe(cell.arm, cell.ft_sensor, xy, float(surface_z_m), config.probe,
                                    float(peg_radius_m), peg_outline, poses=N_POSES if full else 1,
                                    stop_when_inserted=True, material=material)
            went_in = probe.inserted
            state = state_from_wrenches(probe.wrenches) if full and not went_in else np.zeros(STATE_DIM)
            offsets.append(pos.copy())
            states.append(state)
            inserted.append(bool(went_in))
            if went_in:
                success = True
                break
            if t == config.max_steps:
                break
            w0 = time.monotonic()
            history = np.array(actions).reshape(-1, 2)
            a = policy.act(np.array(states), history)
            points = policy.press_points(np.array(states), history, a,
                                         np.array(missed).reshape(-1, 2) - pos)
            policy_s += time.monotonic() - w0
            actions.append(np.asarray(a, dtype=np.float64))
            base, pos = pos, pos + a
            pressed = False
            if len(points):
                # Cheap presses first (the move's own point among them, where the policy
                # ranks it). Where one goes in, that point is the trial's last; the move
                # recorded is the one made to it.
                for move in points:
                    presses += 1
                    if press(base + move):
                        actions[-1] = np.asarray(move, dtype=np.float64)
                        pos = base + move
                        offsets.append(pos.copy())
                        states.append(np.zeros(STATE_DIM))
                        inserted.append(True)
                        success = True
                        break
                if success:
                    break
                missed.extend(base + points)
                # Only a press of the move's own point is its check; else the next probe's is.
                pressed = bool(np.any(np.all(np.abs(points - a) <= 1e-9, axis=1)))
    except DeviceError as e:
        error = f"{type(e).__name__}: {e}"
        log.warning("trial ended by a device error: %s", error)
    return EpisodeResult(
        success=success, steps=len(actions),
        offsets_m=np.array(offsets).reshape(-1, 2), states=np.array(states).reshape(-1, STATE_DIM),
        actions_m=np.array(actions).reshape(-1, 2), inserted=np.array(inserted, dtype=bool),
        robot_time_s=_clock(cell) - t0, policy_time_s=policy_s, presses=presses, error=error,
    )
