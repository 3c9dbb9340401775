"""Signed-distance witnesses for the `clearance` controller, from a plant's SceneGraph.

`ClearanceQuery` turns SceneGraph's ``ComputeSignedDistancePairwiseClosestPoints`` at a plant
context into the `Witnesses` a `ClearanceController` steps from: for each geometry pair with
one geometry on a *moving* body (the arm's links, the held part) and the other on an
*obstacle* body (the target, other parts, the table, the robot's torso) within the
influence distance d₀, its signed distance d [m] and its row ∂d/∂q [m/rad] over the arm's
joints.

Rows: Drake reports a pair (A, B) with witness points Ca on A and Cb on B (``p_ACa``,
``p_BCb``, each in its geometry's frame) and the unit normal ``nhat_BA_W``, along which d
grows when A moves. With A moving, row = n̂ᵀ J_v(Ca); with B moving, row = −n̂ᵀ J_v(Cb);
J_v is ``CalcJacobianTranslationalVelocity`` of the witness point, fixed on its body, w.r.t.
v, restricted to the arm's velocity columns (for revolute joints v = q̇, so the row is
∂d/∂q). The obstacle's witness point is taken as still: obstacle bodies must not move with
the arm's joints (refused at construction).

Which pairs count:
- moving × obstacle only; a pair of two moving geometries (self-collision) is skipped, as
  is any pair with a geometry on neither set;
- `exclude` drops (moving body, obstacle body) pairs that are the objective, not an
  obstacle: the held part against its own target, which a connect action brings into
  contact;
- the query honours SceneGraph's collision filters: a filtered pair never appears.

Shapes: in double precision Drake's signed distance supports every pair of the shapes this
project uses (Baxter's cylinders, boxes, spheres and its torso and pedestal meshes; the
furniture's cylinders and boxes; the table's box). A Mesh counts as its convex hull (Drake's
documented behaviour, and what the torso and pedestal hulls are meant to be). Only a
HalfSpace against anything but a Sphere throws; such a moving × obstacle pair is refused at
construction with a ControllerError naming the shapes, and any other Drake failure of the
query is a ControllerError when it happens.

A witness normal Drake cannot define (two shapes touching at zero distance, or an exact
penetration of a mesh) is NaN, and so is its row: the controller passes it on, the composer
counts a fault and applies no step.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import HalfSpace, QueryObject, SceneGraph, Sphere
from pydrake.multibody.tree import JacobianWrtVariable, Joint
from pydrake.systems.framework import LeafSystem

from ccb.checks import is_finite
from ccb.controllers import Witnesses
from ccb.errors import ControllerError


def _body_index(plant, body, what: str):
    """The index of `body` (a body of `plant`), or a ControllerError naming `what`."""
    index = getattr(body, "index", None)
    if index is None or not hasattr(body, "body_frame"):
        raise ControllerError(f"{what} must be bodies of the plant, not {body!r}")
    index = index()
    if int(index) >= plant.num_bodies() or plant.get_body(index).name() != body.name():
        raise ControllerError(f"{what} must be bodies of the plant, not {body.name()!r}")
    return index


class ClearanceQuery:
    """The witnesses of moving bodies against obstacle bodies on `plant` (with its
    `scene_graph`), within `influence` [m].

    joints: the arm's joints, in the order of the controllers' columns (Joint objects or
    names, one velocity each); moving: the bodies that move with them (None: every body the
    joints carry, `GetBodiesKinematicallyAffectedBy`, which includes a part welded to the
    gripper); obstacles: bodies that the joints do not move; exclude: (moving body, obstacle
    body) pairs that are not obstacles (the held part and its target).

    Not thread-safe (it reuses its buffers); each system or worker owns one.
    """

    def __init__(
        self,
        plant,
        scene_graph,
        joints: Sequence,
        obstacles: Iterable,
        influence: float,
        moving: Iterable | None = None,
        exclude: Iterable[tuple] = (),
    ):
        if not (hasattr(plant, "is_finalized") and plant.is_finalized()):
            raise ControllerError("a clearance query needs a finalized MultibodyPlant")
        if not (plant.geometry_source_is_registered() and isinstance(scene_graph, SceneGraph)):
            raise ControllerError("a clearance query needs a plant registered with a SceneGraph")
        if not (is_finite(influence) and influence > 0):
            raise ControllerError(f"the influence distance must be positive [m], not {influence!r}")
        self.plant, self.influence = plant, float(influence)
        self._query_port = plant.get_geometry_query_input_port()
        inspector = scene_graph.model_inspector()
        joints = [self._joint(plant, j) for j in joints]
        if not joints:
            raise ControllerError("a clearance query needs the arm's joints")
        self.joints = tuple(joints)
        self._columns = np.array([j.velocity_start() for j in joints])
        carried = set(plant.GetBodiesKinematicallyAffectedBy([j.index() for j in joints]))
        if moving is None:
            moving = [plant.get_body(b) for b in sorted(carried)]
        moving = {_body_index(plant, b, "moving bodies") for b in moving}
        obstacles = {_body_index(plant, b, "obstacles") for b in obstacles}
        if not moving or not obstacles:
            raise ControllerError("a clearance query needs moving bodies and obstacle bodies")
        if both := moving & obstacles:
            name = plant.get_body(min(both)).name()
            raise ControllerError(f"body {name!r} cannot be both moving and an obstacle")
        if carried_obstacle := obstacles & carried:
            name = plant.get_body(min(carried_obstacle)).name()
            raise ControllerError(f"obstacle {name!r} moves with the arm's joints")
        self._exclude = set()
        for pair in exclude:
            try:
                m, o = pair
            except (TypeError, ValueError):
                raise ControllerError(
                    f"an excluded pair is (moving body, obstacle body), not {pair!r}"
                ) from None
            m, o = _body_index(plant, m, "excluded pairs"), _body_index(plant, o, "excluded pairs")
            if m not in moving or o not in obstacles:
                raise ControllerError(
                    f"excluded pair ({plant.get_body(m).name()!r}, {plant.get_body(o).name()!r})"
                    " is not a moving body and an obstacle"
                )
            self._exclude.add((m, o))
        # GeometryId -> its body, and for moving geometry its pose in the body frame (R, p),
        # which turns a witness point from the geometry's frame into the body's.
        self._moving, self._obstacle = {}, {}
        for b in moving:
            for g in plant.GetCollisionGeometriesForBody(plant.get_body(b)):
                X = inspector.GetPoseInFrame(g)
                self._moving[g] = (b, X.rotation().matrix(), X.translation())
        for b in obstacles:
            for g in plant.GetCollisionGeometriesForBody(plant.get_body(b)):
                self._obstacle[g] = b
        self._check_shapes(inspector)
        self._frames = {b: plant.get_body(b).body_frame() for b in moving}
        self._world = plant.world_frame()

    @staticmethod
    def _joint(plant, joint) -> Joint:
        if isinstance(joint, str):
            if not plant.HasJointNamed(joint):
                raise ControllerError(f"the plant has no joint {joint!r}")
            joint = plant.GetJointByName(joint)
        if not isinstance(joint, Joint) or joint.num_velocities() != 1:
            raise ControllerError(f"arm joints have one velocity each, not {joint!r}")
        return joint

    def _check_shapes(self, inspector) -> None:
        """Refuse a moving × obstacle pair Drake's signed distance throws on (HalfSpace
        against anything but a Sphere)."""
        shapes = {g: inspector.GetShape(g) for g in (*self._moving, *self._obstacle)}
        for gm, (bm, _, _) in self._moving.items():
            for go, bo in self._obstacle.items():
                a, b = shapes[gm], shapes[go]
                if (bm, bo) in self._exclude or not (
                    isinstance(a, HalfSpace) or isinstance(b, HalfSpace)
                ):
                    continue
                if not (isinstance(a, Sphere) or isinstance(b, Sphere)):
                    raise ControllerError(
                        f"Drake has no signed distance between a {type(a).__name__} and a "
                        f"{type(b).__name__} ({inspector.GetName(gm)!r}, {inspector.GetName(go)!r})"
                    )

    @property
    def num_joints(self) -> int:
        """The arm's joints: the rows' columns."""
        return len(self._columns)

    def pairs(self, plant_context, query_object=None) -> list[tuple]:
        """The kept pairs at `plant_context` (the plant's own context in a diagram with its
        SceneGraph), or of `query_object` (SceneGraph's, at the same configuration):
        (SignedDistancePair, moving GeometryId, sign), sign +1 when A moves."""
        try:
            if query_object is None:
                query_object = self._query_port.Eval(plant_context)
            found = query_object.ComputeSignedDistancePairwiseClosestPoints(self.influence)
        except RuntimeError as e:
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ControllerError(f"the signed distance query failed: {first}") from None
        kept, moving, obstacle, exclude = [], self._moving, self._obstacle, self._exclude
        for pair in found:
            a, b = pair.id_A, pair.id_B
            if a in moving and b in obstacle:
                g, sign, o = a, 1.0, obstacle[b]
            elif b in moving and a in obstacle:
                g, sign, o = b, -1.0, obstacle[a]
            else:  # two moving (self-collision) or not ours
                continue
            if (moving[g][0], o) not in exclude:
                kept.append((pair, g, sign))
        return kept

    def witnesses(self, plant_context, query_object=None) -> Witnesses:
        """The signed distances [m] and rows ∂d/∂q [m/rad] of the kept pairs at
        `plant_context` (the Jacobians' configuration; the distances' too unless
        `query_object` gives them, see `pairs`), as `Witnesses` (k may be 0)."""
        kept = self.pairs(plant_context, query_object)
        n = len(self._columns)
        d = np.empty(len(kept))
        rows = np.empty((len(kept), n))
        by_body: dict = {}
        for i, (pair, g, sign) in enumerate(kept):
            body, R, p = self._moving[g]
            point = R @ (pair.p_ACa if sign > 0 else pair.p_BCb) + p  # [m] in the body frame
            by_body.setdefault(body, []).append((i, point, sign * pair.nhat_BA_W))
            d[i] = pair.distance
        plant = self.plant
        for body, items in by_body.items():
            points = np.array([point for _, point, _ in items]).T  # (3, k) [m]
            J = plant.CalcJacobianTranslationalVelocity(
                plant_context, JacobianWrtVariable.kV, self._frames[body], points,
                self._world, self._world,
            )[:, self._columns]  # fmt: skip
            for k, (i, _, normal) in enumerate(items):
                rows[i] = normal @ J[3 * k : 3 * k + 3]
        return Witnesses(d, rows)


class WitnessSystem(LeafSystem):
    """`ClearanceQuery` as a Drake system: the `Witnesses` at the arm's measured state.

    Inputs: `query_object`, SceneGraph's (connect `scene_graph.get_query_output_port()`);
    `arm_state` [q (n) rad, v (n) rad/s] of the query's joints, in its order. Output:
    `witnesses`, for the `witnesses` input of each ControllerSystem whose controller reads
    them. The distances come from the query object, the rows' Jacobians from a context of
    the plant of its own, at the measured q: the moving bodies' poses depend on the arm's
    joints alone (the query refuses obstacles that move with them)."""

    def __init__(self, query: ClearanceQuery):
        super().__init__()
        if not isinstance(query, ClearanceQuery):
            raise ControllerError(f"a witness system wraps a ClearanceQuery, not {query!r}")
        self.set_name("witnesses")
        self.query = query
        n = query.num_joints
        self._plant_context = query.plant.CreateDefaultContext()
        self._positions = query.plant.GetPositions(self._plant_context)  # [rad, m] buffer
        self._starts = [j.position_start() for j in query.joints]  # the arm's, in its order
        self._query_object = self.DeclareAbstractInputPort(
            "query_object", AbstractValue.Make(QueryObject())
        )
        self._arm_state = self.DeclareVectorInputPort("arm_state", 2 * n)
        empty = Witnesses(np.zeros(0), np.zeros((0, n)))
        self.DeclareAbstractOutputPort(
            "witnesses", lambda: AbstractValue.Make(empty), self._calc_witnesses
        )

    def _calc_witnesses(self, context, output: AbstractValue) -> None:
        plant, positions = self.query.plant, self._positions
        positions[self._starts] = self._arm_state.Eval(context)[: len(self._starts)]
        plant.SetPositions(self._plant_context, positions)
        query_object = self._query_object.Eval(context)
        output.set_value(self.query.witnesses(self._plant_context, query_object))
