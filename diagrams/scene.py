"""Connection-site poses of furniture parts, from the SDFormat frames through Drake.

A goal scene places parts (``ccb.pddl.read_goal_scene``, which reads its YAML once with
``ccb.io.load_yaml``); the sites ride rigidly on their parts, so their world poses are
X_WS = X_WP X_PS. The offsets X_PS are read once per furniture from a small plant of its parts
and cached.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from pydrake.multibody.plant import MultibodyPlant

from ccb.errors import ModelError, PlanningError
from ccb.models.furniture import FurnitureSpec, add_furniture, decode_site_name, make_parser
from ccb.pddl import infer_goal, read_goal_scene


def site_offsets(spec: FurnitureSpec) -> dict[str, dict[str, np.ndarray]]:
    """part -> site frame name -> X_PS (4x4, read-only): each connection site in its part."""
    return _site_offsets(spec)


@functools.cache
def _site_offsets(spec: FurnitureSpec) -> dict[str, dict[str, np.ndarray]]:
    plant = MultibodyPlant(time_step=0.0)
    instances = add_furniture(plant, make_parser(plant), spec)
    plant.Finalize()
    context = plant.CreateDefaultContext()
    offsets = {}
    for part, instance in instances.items():
        bodies = plant.GetBodyIndices(instance)
        if len(bodies) != 1:
            raise ModelError(f"part '{part}' of '{spec.name}' must be one link, not {len(bodies)}")
        body_frame = plant.get_body(bodies[0]).body_frame()
        offsets[part] = {}
        for index in plant.GetFrameIndices(instance):
            frame = plant.get_frame(index)
            if "conn_site" in frame.name():
                decode_site_name(frame.name())  # ModelError if malformed
                X_PS = frame.CalcPose(context, body_frame).GetAsMatrix4()
                X_PS.setflags(write=False)
                offsets[part][frame.name()] = X_PS
    return offsets


def site_poses(
    spec: FurnitureSpec, part_poses: Mapping[str, np.ndarray]
) -> dict[tuple[str, str], np.ndarray]:
    """(part, site frame name) -> X_WS (4x4) of every connection site of the posed parts.

    part_poses: part -> X_WP, its world pose (4x4 or RigidTransform). Raises ModelError for a
    part the furniture lacks or a pose that is not 4x4.
    """
    offsets = site_offsets(spec)
    out = {}
    for part, X_WP in part_poses.items():
        spec.part(part)  # ModelError naming the parts if unknown
        if hasattr(X_WP, "GetAsMatrix4"):
            X_WP = X_WP.GetAsMatrix4()
        X_WP = np.asarray(X_WP, dtype=float)
        if X_WP.shape != (4, 4):
            raise ModelError(f"the pose of part '{part}' must be 4x4, not shape {X_WP.shape}")
        for site, X_PS in offsets[part].items():
            out[part, site] = X_WP @ X_PS
    return out


def goal_from_scene(spec: FurnitureSpec, path: str | Path) -> tuple[tuple[str, str], ...]:
    """The (part, target) connections that hold in the assembled example scene at ``path``.

    The scene's parts must belong to ``spec`` and its ``furniture`` name must be ``spec.name``;
    a part the scene leaves out is connected to nothing. Raises PlanningError otherwise, or
    when no connection holds.
    """
    where = f"The goal scene {str(path)!r}"
    furniture, poses = read_goal_scene(path)  # PlanningError if unreadable or malformed
    if furniture != spec.name:
        raise PlanningError(f"{where} shows the furniture {furniture!r}, not {spec.name!r}.")
    names = [p.name for p in spec.parts]
    for part in poses:
        if part not in names:
            raise PlanningError(
                f"{where} places {part!r}, which is not a part of {spec.name} "
                f"(its parts are: {', '.join(names)})."
            )
    shown = dataclasses.replace(
        spec,
        connections=tuple(c for c in spec.connections if c.part in poses and c.target in poses),
    )
    sites = site_poses(spec, poses)
    goal = infer_goal(shown, sites)
    joined = _undeclared_join(spec, sites)
    if joined is not None:
        connections = ", ".join(f"{c.part} → {c.target}" for c in spec.connections)
        raise PlanningError(
            f"{where} joins {joined[0]!r} and {joined[1]!r}, which {spec.name} does not connect "
            f"(its connections: {connections})."
        )
    if not goal:
        raise PlanningError(f"{where} shows no connection: no two part sites coincide.")
    return goal


def _undeclared_join(spec: FurnitureSpec, sites, position_tol=0.005, angle_tol=0.05):
    """Two parts whose sites coincide (as `infer_goal` tests it: origins and z axes) but
    which the furniture does not connect, e.g. the seat straight on the base; else None."""
    declared = {frozenset((c.part, c.target)) for c in spec.connections}
    items = list(sites.items())
    for i, ((part_a, _), X_a) in enumerate(items):
        for (part_b, _), X_b in items[i + 1 :]:
            if part_a == part_b or frozenset((part_a, part_b)) in declared:
                continue
            distance = np.linalg.norm(X_a[:3, 3] - X_b[:3, 3])
            cos = float(np.clip(X_a[:3, 2] @ X_b[:3, 2], -1.0, 1.0))
            if distance <= position_tol and np.arccos(cos) <= angle_tol:
                return part_a, part_b
    return None
