"""Clutter for walkouts: K boxes near the path from the held part's site to its goal.

A walkout with ``WalkoutConfig.obstacles = K`` has K obstacle bodies in its plants, each a
box `SIZE` [m] welded to a world frame whose pose is a context parameter (as the target's),
parked `PARKED` far below the scene until a walkout places it. Placement (`candidates`):
obstacle k's centre lies on the segment from the held site at the start to the site at the
goal, at a fraction U[`SPAN`] along it, moved off it by U[0, `OFFSET`] in a random direction
across it, with its long axis vertical (world z) and a random yaw; a candidate that touches
the arm or the held part at the start or at the goal is drawn again (`WalkoutWorker`
checks, up to its sample tries). Boxes may overlap each other or the target: welded to the
world, they are not checked against each other (as SceneGraph filters them). So the straight
path of the held part crosses or grazes each box, and only a motion that goes around it
avoids contact.

Draws come from their own stream, ``default_rng([walkout seed, STREAM])``, so a walkout's
start and goal are the same with and without obstacles, and a given start (an online or
paired walkout) gets the same obstacles as a sampled one of that seed.
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.tree import FixedOffsetFrame

SIZE = (0.06, 0.06, 0.30)  # [m] a box: about a table leg's footprint, taller than a part
SPAN = (0.3, 0.7)  # fraction of the start-to-goal segment the centre lies at
OFFSET = 0.04  # [m] the most the centre lies off the segment
STREAM = 0x0B57  # the obstacles' rng stream, beside the walkout seed
PARKED_Z = -10.0  # [m] where an unplaced obstacle waits, far below everything


def name(k: int) -> str:
    """The model, body and frame name of obstacle k (its anchor is ``<name>_anchor``)."""
    return f"obstacle_{k}"


def sdf(k: int) -> str:
    """A standalone SDFormat model of obstacle k: one box, its frame at the box's centre,
    point contact with the furniture's friction."""
    sx, sy, sz = SIZE
    box = f"<geometry><box><size>{sx} {sy} {sz}</size></box></geometry>"
    return (
        '<sdf version="1.9" xmlns:drake="http://drake.mit.edu">'
        f'<model name="{name(k)}"><link name="{name(k)}">'
        "<inertial><mass>1.0</mass></inertial>"
        f'<collision name="box">{box}<drake:proximity_properties>'
        "<drake:mu_static>0.8</drake:mu_static><drake:mu_dynamic>0.7</drake:mu_dynamic>"
        "</drake:proximity_properties></collision>"
        f'<visual name="box">{box}<material><diffuse>0.55 0.55 0.6 1</diffuse></material>'
        "</visual></link></model></sdf>"
    )


def parked(k: int) -> RigidTransform:
    """Obstacle k's pose while unplaced: far below, apart from the others."""
    return RigidTransform([0.0, 2.0 * k, PARKED_Z])


def add_obstacles(plant, parser, count: int) -> None:
    """Add `count` obstacles to `plant` (before Finalize), each welded to its anchor frame
    at its parked pose."""
    for k in range(count):
        (model,) = parser.AddModelsFromString(sdf(k), "sdf")
        anchor = plant.AddFrame(
            FixedOffsetFrame(f"{name(k)}_anchor", plant.world_frame(), parked(k))
        )
        plant.WeldFrames(anchor, plant.GetBodyByName(name(k), model).body_frame())


def set_poses(plant, plant_context, poses) -> None:
    """Place obstacle k at poses[k] (a RigidTransform) in `plant_context`, and park the
    others of the plant's."""
    k = 0
    while plant.HasFrameNamed(f"{name(k)}_anchor"):
        X = poses[k] if k < len(poses) else parked(k)
        plant.GetFrameByName(f"{name(k)}_anchor").SetPoseInParentFrame(plant_context, X)
        k += 1


def candidate(rng: np.random.Generator, p_start: np.ndarray, p_goal: np.ndarray) -> RigidTransform:
    """One draw of an obstacle's pose near the segment from p_start to p_goal [m] (module
    note)."""
    segment = p_goal - p_start
    centre = p_start + rng.uniform(*SPAN) * segment
    across = np.cross(segment, rng.normal(size=3))  # a random direction across the segment
    norm = np.linalg.norm(across)
    if norm > 1e-9:
        centre = centre + rng.uniform(0.0, OFFSET) * across / norm
    return RigidTransform(RotationMatrix.MakeZRotation(rng.uniform(0.0, 2 * np.pi)), centre)
