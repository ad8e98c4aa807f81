"""A node's path parameters: resolved where they were set, stored to start it from anywhere.

A relative ``filter.model_params`` in a parameter file is relative to that file
(:func:`afm_stage_sim.io.parameter_file.resolve_parameter_paths`).  Kept relative, the
node's own ``ros2 param dump``, saved in another folder, would resolve it against
that folder and fail to start; so a node stores each path it resolved in its
portable form (:func:`afm_stage_sim.io.paths.portable_path`: ``package://afm_stage/...``
inside the package's share, else absolute), at start-up and after a live change.
"""

from __future__ import annotations

import sys
from typing import Dict, List, Mapping

from rclpy.node import Node
from rclpy.parameter import Parameter

from afm_stage_sim.io.parameter_file import resolve_parameter_paths
from afm_stage_sim.io.paths import PATH_PARAMETERS, portable_path

__all__ = ['resolved_paths', 'adopt_portable_paths', 'keep_paths_portable']


def resolved_paths(node: Node, values: Mapping[str, object]) -> Dict[str, object]:
    """Return ``values`` with the path parameters resolved where they were set."""
    return resolve_parameter_paths(values, node.get_fully_qualified_name(), sys.argv)


def adopt_portable_paths(node: Node, values: Mapping[str, object]) -> Dict[str, object]:
    """Resolve the path parameters of ``values`` and store them portable on ``node``.

    For start-up, before the node adds its parameter callbacks; returns the
    resolved values.
    """
    resolved = resolved_paths(node, values)
    changed = [Parameter(name, value=portable_path(str(resolved[name])))
               for name in PATH_PARAMETERS if isinstance(values.get(name), str) and values[name]
               and portable_path(str(resolved[name])) != values[name]]
    if changed:
        node.set_parameters(changed)
    return resolved


def keep_paths_portable(node: Node, params: List[Parameter]) -> None:
    """Post-set callback: store a path parameter just set live in its portable form.

    The second set finds the value portable already and sets nothing more.
    """
    changed = []
    for p in params:
        if p.name in PATH_PARAMETERS and isinstance(p.value, str) and p.value:
            # Resolved as the node's on-set callback resolved it.
            portable = portable_path(str(resolved_paths(node, {p.name: p.value})[p.name]))
            if portable != p.value:
                changed.append(Parameter(p.name, value=portable))
    if changed:
        node.set_parameters(changed)
