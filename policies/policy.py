"""The interface every insertion controller implements (MPC, RL, spiral, random, nn).

A policy sees the episode so far: the measured multi-pose states F_1..F_t and the moves it
made a_1..a_{t-1}; it returns the next xy move in metres. It never sees absolute positions:
the workspace is a disc around where the episode started (the rough-align point).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class MoveLimits:
    """Limits every policy's output is clipped to.

    Attributes:
        step_limit_m: longest single xy move.
        workspace_radius_m: the episode never leaves this disc around its start point.
    """

    step_limit_m: float = 0.004
    workspace_radius_m: float = 0.006

    def clip(self, action_m: NDArray[np.float64], offset_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """Clip `action_m` to the step limit, then keep `offset_m + action` in the disc.

        Args:
            action_m: (2,) proposed move.
            offset_m: (2,) displacement so far from the episode's start.
        """
        a = np.asarray(action_m, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"policy produced a non-finite action {a}")
        n = float(np.linalg.norm(a))
        if n > self.step_limit_m:
            a = a * (self.step_limit_m / n)
        target = np.asarray(offset_m, dtype=np.float64) + a
        r = float(np.linalg.norm(target))
        if r > self.workspace_radius_m:
            a = target * (self.workspace_radius_m / r) - offset_m
        return a


class Policy(abc.ABC):
    """A controller mapping the state history to the next move."""

    #: Registry name (`mpc`, `rl`, `spiral`, `random`, `nn`).
    name: str = "policy"
    #: Whether `press_points` presses the move's own point before the `alternatives`. False:
    #: the alternatives rank it among themselves (where they leave it out, the next probe's
    #: upright pose is its check). A policy whose move is one step of a longer way (RL's unit
    #: moves) should not spend the first press on a point it does not expect to be the hole.
    press_move_first: bool = True

    def __init__(self, limits: MoveLimits | None = None) -> None:
        self.limits = limits or MoveLimits()

    @abc.abstractmethod
    def reset(self, goal_state: NDArray[np.float64] | None, seed: int) -> None:
        """Start a new episode toward `goal_state` (the inserted state F_g, when known)."""

    @abc.abstractmethod
    def propose(
        self, states: NDArray[np.float64], actions: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """The raw next move before limits.

        Args:
            states: (t, 30) measured states F_1..F_t (t >= 1), physical units.
            actions: (t-1, 2) moves already made, metres.
        """

    def act(self, states: NDArray[np.float64], actions: NDArray[np.float64]) -> NDArray[np.float64]:
        """The next move in metres, clipped to the step limit and the workspace disc."""
        states = np.asarray(states, dtype=np.float64).reshape(-1, 30)
        actions = np.asarray(actions, dtype=np.float64).reshape(-1, 2)
        if len(actions) != len(states) - 1:
            raise ValueError(f"{len(states)} states need {len(states) - 1} past actions, got {len(actions)}")
        offset = actions.sum(axis=0) if len(actions) else np.zeros(2)
        return self.limits.clip(self.propose(states, actions), offset)

    def alternatives(
        self, states: NDArray[np.float64], actions: NDArray[np.float64], action: NDArray[np.float64],
        missed: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """Further moves worth an upright press alone when the press after `action` misses.

        The episode presses them, best first, before it measures the next state (a press
        costs a fraction of a multi-pose probe). They are moves from the same position as
        `action` (the latest state's); `press_points` drops any the limits forbid. With
        `press_move_first` False they may include `action` itself. The default has none.

        Args:
            states, actions: as for `act`.
            action: the move `act` returned.
            missed: (m, 2) moves from the same position to the points this episode has
                already pressed upright without going in (earlier rounds' presses). The
                probed positions follow from `actions`. An implementation should not offer
                them again: the same press misses the same way.

        Returns:
            (k, 2) moves in metres, k >= 0.
        """
        return np.zeros((0, 2))

    def press_points(
        self, states: NDArray[np.float64], actions: NDArray[np.float64], action: NDArray[np.float64],
        missed: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """The moves to press after `action`, in order: `action` itself first (where
        `press_move_first`), then the `alternatives` within the limits. Moves past the step
        limit, out of the workspace disc or not finite are dropped (clipping would stack
        them on the border; the 1e-6 slack lets float32 points on a limit through). None
        when there are no alternatives: then nothing is pressed and the next probe's
        upright pose checks the move.

        `missed` is passed on to `alternatives` (as there: moves from the latest state's
        position to earlier presses that did not go in).

        What the episode and `PressAlternatives` press; override `alternatives`, not this.
        """
        gone = np.zeros((0, 2)) if missed is None else np.asarray(missed, dtype=np.float64).reshape(-1, 2)
        moves = np.asarray(self.alternatives(states, actions, action, gone), dtype=np.float64).reshape(-1, 2)
        done = np.asarray(actions, dtype=np.float64).reshape(-1, 2)
        offset = done.sum(axis=0) if len(done) else np.zeros(2)
        ok = (np.all(np.isfinite(moves), axis=1)
              & (np.linalg.norm(moves, axis=1) <= self.limits.step_limit_m * (1 + 1e-6))
              & (np.linalg.norm(offset + moves, axis=1) <= self.limits.workspace_radius_m * (1 + 1e-6)))
        moves = moves[ok]
        if len(moves) == 0 or not self.press_move_first:
            return moves
        return np.vstack([np.asarray(action, dtype=np.float64).reshape(1, 2), moves])
