"""The insertion skill as a reusable subtree: the paper's loop, usable from Python and YAML.

    Sequence insertion
      HoleSite         site      where the cell expects the hole
      RoughAlign       align     camera: the hole nearest the expected position; arm above it
      StartEpisode     start     a fresh episode at the aligned point
      Retry(max_steps) steps
        Sequence step
          MultiposeSample  sample   the 30-d state F_t and the peg-is-in flag
          Selector in_or_move
            SuccessCheck   in       SUCCESS: the peg is in, the skill succeeds
            Sequence move
              DynamicsPredict predict   score the model's last prediction
              PolicyStep      policy_step   a_t from the policy; the arm moves
              PressAlternatives press      upright presses at the points the policy
                                            ranks (MPC, RL; the new point among them):
                                            SUCCESS when one goes in; FAILURE (go round
                                            again) when none does or there are none

In a tree file it is one node (`Insertion`, registered through the `pegskill.behaviours`
entry point group): ``- Insertion: {name: first, hole: round-15, policy: mpc}``. Every key
lives in the instance's namespace (`/first/episode`, ...), so two insertions never share
keys. From Python:

    >>> from skills.insertion import insertion_subtree
    >>> root = insertion_subtree(name="first", hole="square-20", policy="spiral")
    >>> [c.name for c in root.children]
    ['site', 'align', 'start', 'steps']

Swap the camera alignment for the known-site one (no camera needed) with the mock
mechanism: `trees.load(path, mocks={"align": "KnownHoleAlign"})` or
`pegskill run --align known`.
"""

from __future__ import annotations

import math
from typing import Any

import py_trees

from trees.model import Node, TreeDef

#: The skill's parameters and their defaults (None: required).
PARAMS: dict[str, Any] = {
    "hole": None,
    "policy": "mpc",
    "max_steps": 6,
    "f_max_n": 10.0,
    "delta_rad": math.radians(30.0),
    "model": "",
}
PARAM_TYPES: dict[str, Any] = {
    "hole": str,
    "policy": str,
    "max_steps": int,
    "f_max_n": float,
    "delta_rad": float,
    "model": str,
}
PARAM_DOCS = {
    "hole": "hole name (catalogue or hole file)",
    "policy": "mpc | rl | spiral | random | nn",
    "max_steps": "most probes (paper: 6)",
    "f_max_n": "probe contact threshold, N",
    "delta_rad": "tilt of the tilted probe poses, rad (paper: 30 deg)",
    "model": "dynamics checkpoint, '' = the runtime's (adapted) model for the hole",
}


def _n(type_: str, name: str, children: list[Node] | None = None, child_key: str = "", **params: Any) -> Node:
    return Node(
        type_,
        name,
        dict(params),
        list(children or []),
        child_key=child_key or ("children" if children is not None else ""),
    )


def insertion_template() -> TreeDef:
    """The skill as a parameterised tree (what the `Insertion` node type instantiates)."""
    move = _n(
        "Sequence",
        "move",
        [
            _n(
                "DynamicsPredict",
                "predict",
                episode="{episode}",
                model="{model}",
                predicted_state="{predicted_state}",
                prediction_error="{prediction_error}",
            ),
            _n(
                "PolicyStep",
                "policy_step",
                episode="{episode}",
                policy="{policy}",
                model="{model}",
                max_steps="{max_steps}",
                action="{action}",
                alternatives="{alternatives}",
            ),
            _n(
                "PressAlternatives",
                "press",
                episode="{episode}",
                alternatives="{alternatives}",
                f_max_n="{f_max_n}",
                inserted="{inserted}",
                depth_m="{depth_m}",
            ),
        ],
    )
    step = _n(
        "Sequence",
        "step",
        [
            _n(
                "MultiposeSample",
                "sample",
                episode="{episode}",
                f_max_n="{f_max_n}",
                delta_rad="{delta_rad}",
                policy="{policy}",
                state="{state}",
                inserted="{inserted}",
                depth_m="{depth_m}",
            ),
            _n(
                "Selector",
                "in_or_move",
                [
                    _n("SuccessCheck", "in", inserted="{inserted}", depth_m="{depth_m}"),
                    move,
                ],
            ),
        ],
    )
    root = _n(
        "Sequence",
        "insertion",
        [
            _n(
                "HoleSite",
                "site",
                hole="{hole}",
                expected_xy="{expected_xy}",
                expected_surface_z="{expected_surface_z}",
            ),
            _n(
                "RoughAlign",
                "align",
                expected_xy="{expected_xy}",
                expected_surface_z="{expected_surface_z}",
                hole_xy="{hole_xy}",
                surface_z="{surface_z}",
            ),
            _n(
                "StartEpisode",
                "start",
                hole="{hole}",
                xy_m="{hole_xy}",
                surface_z_m="{surface_z}",
                episode="{episode}",
            ),
            Node("Retry", "steps", {"num_failures": "{max_steps}"}, [step], child_key="child"),
        ],
    )
    return TreeDef(
        "Insertion",
        root,
        dict(PARAMS),
        param_types=dict(PARAM_TYPES),
        param_docs=dict(PARAM_DOCS),
        doc="The paper's insertion: rough align, then up to max_steps of sample, check, predict, move, "
        "press.",
    )


INSERTION = insertion_template()


def insertion_subtree(
    name: str = "insertion", namespace: str = "/", align: str = "camera", **params: Any
) -> py_trees.behaviour.Behaviour:
    """Build the insertion skill as a py_trees subtree.

    Args:
        name: the instance name; its keys live under `namespace/name/`.
        namespace: the parent namespace.
        align: `camera` (RoughAlign) or `known` (KnownHoleAlign: the known site plus a
            rough-align error, no camera).
        **params: the skill's parameters (see `PARAMS`): literals or `{key}` references.

    Raises:
        trees.errors.TreeError: unknown or mistyped parameters.
    """
    from trees.loader import build_template

    template = insertion_template()
    if align == "known":
        for node in _walk(template.root):
            if node.name == "align":
                node.type = "KnownHoleAlign"
    elif align != "camera":
        raise ValueError(f"align must be 'camera' or 'known', got {align!r}")
    return build_template(template, name=name, namespace=namespace, **params)


def _walk(node: Node) -> list[Node]:
    out = [node]
    for c in node.children:
        out.extend(_walk(c))
    return out
