"""The fixed dependencies behaviours receive through `setup(runtime=...)`.

Devices come as `cell=Cell`; everything else the insertion needs and that does not change
during a run (hole geometry, dynamics checkpoints, goal datasets, the policy factory, named
poses, the probe configuration) comes as one `Runtime`. Each source is an injectable
callable, so unit tests hand in fakes and the CLI hands in the real loaders. Loaded models
and built policies are cached per (hole, path) and (policy, hole).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from devices.interfaces import Pose
from devices.probing import ProbeConfig
from policies.data import GridDataset
from policies.dynamics import DynamicsModel
from policies.policy import MoveLimits, Policy

if TYPE_CHECKING:
    from devices.sim.holes import HoleSpec

log = logging.getLogger(__name__)


class RuntimeLookupError(LookupError):
    """The runtime has no entry for a hole, a model, a policy or a named pose."""


def _default_hole_lookup(name: str) -> HoleSpec:
    from devices.sim.holes import get_hole

    return get_hole(name)


def _default_model_loader(path: Path) -> DynamicsModel:
    from policies.checkpoint import load_checkpoint

    return load_checkpoint(path)


def _default_policy_factory(
    name: str,
    model: DynamicsModel | None,
    dataset: GridDataset | None,
    limits: MoveLimits,
    seed: int,
    **options: Any,
) -> Policy:
    from policies.registry import make_policy

    return make_policy(name, model, dataset, limits, seed, **options)


@dataclass
class Runtime:
    """Models, datasets, poses and factories shared by a tree's behaviours.

    Attributes:
        holes: extra hole specs by name (hole files), searched before `hole_lookup`.
        hole_lookup: name -> `HoleSpec` (default: the sim catalogue).
        model_paths: hole name -> dynamics checkpoint (e.g. the adapted model).
        default_model_path: checkpoint for holes without an entry (the pretrained model).
        model_loader: checkpoint path -> `DynamicsModel`.
        datasets: hole name -> grid dataset (goal state, nearest-neighbour baseline).
        policy_model_paths: (policy name, hole name) -> checkpoint for that policy alone,
            preferred by `policy` over the hole's (a controller adapted on other points).
        policy_datasets: (policy name, hole name) -> the points that checkpoint was
            adapted on.
        policy_files: (policy name, hole name) -> a trained policy file (the RL policy)
            to load instead of training one inside the model.
        policy_factory: `make_policy`-compatible factory.
        policy_options: extra keyword arguments per policy name.
        named_poses: pose name -> TCP pose (base frame), for `MoveTo`.
        hole_sites: hole name -> ((x, y) centre, surface z) in the base frame where the
            cell knows it (the sim world, a calibrated fixture), for `KnownHoleAlign`.
        probe: probe parameters; a behaviour's f_max/delta ports override its fields.
        seed: base seed of the policies.
    """

    holes: dict[str, HoleSpec] = field(default_factory=dict)
    hole_lookup: Callable[[str], HoleSpec] = _default_hole_lookup
    model_paths: dict[str, Path] = field(default_factory=dict)
    default_model_path: Path | None = None
    model_loader: Callable[[Path], DynamicsModel] = _default_model_loader
    datasets: dict[str, GridDataset] = field(default_factory=dict)
    policy_model_paths: dict[tuple[str, str], Path] = field(default_factory=dict)
    policy_datasets: dict[tuple[str, str], GridDataset] = field(default_factory=dict)
    policy_files: dict[tuple[str, str], Path] = field(default_factory=dict)
    policy_factory: Callable[..., Policy] = _default_policy_factory
    policy_options: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    named_poses: dict[str, Pose] = field(default_factory=dict)
    hole_sites: dict[str, tuple[tuple[float, float], float]] = field(default_factory=dict)
    probe: ProbeConfig = field(default_factory=ProbeConfig)
    seed: int = 0

    def __post_init__(self) -> None:
        self._models: dict[Path, DynamicsModel] = {}
        self._policies: dict[tuple[str, str, str], Policy] = {}
        self._lock = threading.Lock()

    def hole(self, name: str) -> HoleSpec:
        """The hole spec called `name`."""
        if name in self.holes:
            return self.holes[name]
        try:
            return self.hole_lookup(name)
        except (KeyError, LookupError, ValueError) as e:
            raise RuntimeLookupError(f"unknown hole {name!r}: {e}") from e

    def model_path(self, hole: str, path: str = "") -> Path | None:
        """The checkpoint for `hole`: `path` when given, else the hole's, else the default."""
        if path:
            return Path(path)
        return self.model_paths.get(hole, self.default_model_path)

    def model(self, hole: str, path: str = "") -> DynamicsModel | None:
        """The (cached) dynamics model for `hole`, or None when the runtime has none."""
        p = self.model_path(hole, path)
        if p is None:
            return None
        with self._lock:
            if p not in self._models:
                model = self.model_loader(p)
                model.eval()
                self._models[p] = model
            return self._models[p]

    def dataset(self, hole: str) -> GridDataset | None:
        """The grid dataset for `hole` (goal state), or None."""
        return self.datasets.get(hole)

    def goal_state(self, hole: str) -> Any:
        """F_g for `hole` from its dataset, or None."""
        ds = self.dataset(hole)
        if ds is None:
            return None
        try:
            return ds.goal_state()
        except ValueError:
            return None

    def policy(self, name: str, hole: str, model_path: str = "", limits: MoveLimits | None = None) -> Policy:
        """The (cached) policy `name` for `hole` (on its own checkpoint where it has one)."""
        if not model_path and (name, hole) in self.policy_model_paths:
            model_path = str(self.policy_model_paths[(name, hole)])
        key = (name, hole, model_path)
        with self._lock:
            cached = self._policies.get(key)
        if cached is not None:
            return cached
        model = self.model(hole, model_path)
        dataset = self.policy_datasets.get((name, hole))
        options = dict(self.policy_options.get(name, {}))
        if (name, hole) in self.policy_files:
            options["policy_path"] = str(self.policy_files[(name, hole)])
        built = self.policy_factory(
            name,
            model,
            dataset if dataset is not None else self.dataset(hole),
            limits or MoveLimits(),
            self.seed,
            **options,
        )
        with self._lock:
            self._policies[key] = built
        return built

    def hole_site(self, name: str) -> tuple[tuple[float, float], float]:
        """((x, y), surface z) of hole `name`, or `RuntimeLookupError` listing the known ones."""
        try:
            return self.hole_sites[name]
        except KeyError:
            known = ", ".join(sorted(self.hole_sites)) or "none"
            raise RuntimeLookupError(f"no known site for hole {name!r} (known: {known})") from None

    def named_pose(self, name: str) -> Pose:
        """The named pose, or `RuntimeLookupError` listing the known names."""
        try:
            return self.named_poses[name]
        except KeyError:
            known = ", ".join(sorted(self.named_poses)) or "none"
            raise RuntimeLookupError(f"no named pose {name!r} (known: {known})") from None
