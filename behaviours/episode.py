"""The record of one insertion episode, carried on the blackboard under one key.

The policy sees the episode so far (states F_1..F_t, moves a_1..a_{t-1}); the dynamics
behaviour adds its predictions; the run summary draws the probe path from it. It is data
that changes during a run, so it lives on the blackboard (never devices or models).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from policies.state import STATE_DIM


@dataclass
class Episode:
    """One insertion attempt at one hole.

    Attributes:
        hole: name of the hole (a catalogue name or a hole file's name).
        start_xy_m: (2,) where the episode started (the rough-align point), base frame.
        surface_z_m: the board's top surface height, base frame.
        xy_m: (2,) the current probe point, base frame.
        states: measured 30-d states F_1..F_t (N, N·m).
        actions: moves a_1..a_{t-1} made after each state, metres.
        probe_xy_m: the xy of each probe, base frame (the path the summary draws).
        depths_m: depth below the surface the upright probe reached, per probe.
        presses_xy_m: the xy of each upright press between probes (`PressAlternatives`).
        pressed_in: the episode ended on such a press; its record (state, xy, depth) is
            then the last entry of `states` and the others, as a probe that went in.
        inserted: the last probe went in.
        predictions: the dynamics model's prediction of each state from F_2 on.
        prediction_errors: the paper's Err between each prediction and the measured state.
        model_hidden: the dynamics model's recurrent state after the last transition.
        errors: what failed during the episode (policy, device), with the step.
    """

    hole: str
    start_xy_m: NDArray[np.float64]
    surface_z_m: float
    xy_m: NDArray[np.float64] = field(default_factory=lambda: np.zeros(2))
    states: list[NDArray[np.float64]] = field(default_factory=list)
    actions: list[NDArray[np.float64]] = field(default_factory=list)
    probe_xy_m: list[NDArray[np.float64]] = field(default_factory=list)
    depths_m: list[float] = field(default_factory=list)
    presses_xy_m: list[NDArray[np.float64]] = field(default_factory=list)
    pressed_in: bool = False
    inserted: bool = False
    predictions: list[NDArray[np.float64]] = field(default_factory=list)
    prediction_errors: list[float] = field(default_factory=list)
    model_hidden: Any = None
    errors: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.start_xy_m = np.asarray(self.start_xy_m, dtype=np.float64).reshape(2)
        if not np.any(self.xy_m):
            self.xy_m = self.start_xy_m.copy()

    @property
    def steps(self) -> int:
        """Probes made so far (with the press that went in, where one did)."""
        return len(self.states)

    def states_array(self) -> NDArray[np.float64]:
        """(t, 30) states."""
        return np.asarray(self.states, dtype=np.float64).reshape(-1, STATE_DIM)

    def actions_array(self) -> NDArray[np.float64]:
        """(t-1, 2) actions."""
        return np.asarray(self.actions, dtype=np.float64).reshape(-1, 2)

    def offset_m(self) -> NDArray[np.float64]:
        """(2,) current displacement from the start point."""
        return np.asarray(self.xy_m - self.start_xy_m, dtype=np.float64)
