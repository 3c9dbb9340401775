"""Furniture models in a real Drake plant: instances, frames, site names, rest and contact."""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import SceneGraph
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import PackageMap
from pydrake.multibody.plant import (
    AddMultibodyPlantSceneGraph,
    DiscreteContactApproximation,
    MultibodyPlant,
)
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, Diagram, DiagramBuilder

from ccb.errors import ModelError
from ccb.models.furniture import (
    GRASP_FRAME,
    WORK_TABLE_HEIGHT,
    WORK_TABLE_SIZE,
    FurnitureSpec,
    add_furniture,
    decode_site_name,
    encode_site_name,
    furniture_names,
    load_furniture,
    make_parser,
    package_map_dir,
    work_table_sdf,
)

GAP = 0.02  # [m] between footprints in the test layout
FINGER_GAP = (0.0065, 0.048)  # [m] Baxter's fingertip gap, closed to open


@dataclass
class World:
    spec: FurnitureSpec
    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: object
    instances: dict[str, ModelInstanceIndex]
    work_table: ModelInstanceIndex

    def contexts(self) -> tuple[Context, Context, Context]:
        """A fresh (diagram, plant, scene graph) context triple, parts at their rest layout."""
        context = self.diagram.CreateDefaultContext()
        plant_context = self.plant.GetMyContextFromRoot(context)
        for part, X_WP in rest_layout(self.spec).items():
            self.plant.SetFreeBodyPose(plant_context, self.body(part), X_WP)
        return context, plant_context, self.scene_graph.GetMyContextFromRoot(context)

    def body(self, part: str):
        return self.plant.get_body(self.plant.GetBodyIndices(self.instances[part])[0])

    def frame(self, part: str, name: str):
        return self.plant.GetFrameByName(name, self.instances[part])


def rest_layout(spec: FurnitureSpec) -> dict[str, RigidTransform]:
    """Rest poses X_WP in a row along y on the work table, footprints GAP apart."""
    radii = [p.footprint_radius for p in spec.parts]
    y = -(2 * sum(radii) + GAP * (len(radii) - 1)) / 2
    assert -y < 0.6, "the test layout must fit on the 1.2 m work table"
    poses = {}
    for p in spec.parts:
        poses[p.name] = RigidTransform(
            [0.0, y + p.footprint_radius, WORK_TABLE_HEIGHT + p.rest_height]
        )
        y += 2 * p.footprint_radius + GAP
    return poses


@pytest.fixture(scope="module", params=furniture_names())
def world(request) -> World:
    spec = load_furniture(request.param)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=1e-3)
    plant.set_discrete_contact_approximation(DiscreteContactApproximation.kSap)
    parser = make_parser(plant)
    (work_table,) = parser.AddModelsFromString(work_table_sdf(WORK_TABLE_SIZE), "sdf")
    plant.WeldFrames(
        plant.world_frame(),
        plant.GetFrameByName("work_table", work_table),
        RigidTransform([0.0, 0.0, WORK_TABLE_HEIGHT]),
    )
    instances = add_furniture(plant, parser, spec)
    plant.Finalize()
    diagram = builder.Build()
    return World(spec, diagram, plant, scene_graph, instances, work_table)


def test_package_xml_names_ccb():
    package_map = PackageMap.MakeEmpty()
    package_map.AddPackageXml(str(package_map_dir() / "package.xml"))
    assert Path(package_map.GetPath("ccb")) == package_map_dir()


def test_each_part_is_one_free_body(world):
    plant, spec = world.plant, world.spec
    assert list(world.instances) == [p.name for p in spec.parts]
    for p in spec.parts:
        instance = world.instances[p.name]
        assert plant.GetModelInstanceName(instance) == f"{spec.name}::{p.name}"
        (index,) = plant.GetBodyIndices(instance)
        body = plant.get_body(index)
        assert body.is_floating_base_body()
        assert 0.1 <= body.default_mass() <= 1.0, (p.name, body.default_mass())


def test_site_and_grasp_frames_exist(world):
    plant, spec = world.plant, world.spec
    for c in spec.connections:
        for part, site in ((c.part, c.part_site), (c.target, c.target_site)):
            assert plant.HasFrameNamed(site, world.instances[part]), (part, site)
            assert world.frame(part, site).body().index() == world.body(part).index()
    for p in spec.free_parts:
        assert plant.HasFrameNamed(GRASP_FRAME, world.instances[p.name]), p.name
    connected = {c.part for c in spec.connections} | {c.target for c in spec.connections}
    assert connected == {p.name for p in spec.parts}


@pytest.mark.parametrize(
    "ikea, sdf",
    [
        ("column-base,0,90,180,270,conn_site1", "column-base__0_90_180_270__conn_site1"),
        ("leg0-top,,conn_site1", "leg0-top____conn_site1"),
        ("seat_back-seat,-90,90,conn_site12", "seat_back-seat__-90_90__conn_site12"),
    ],
)
def test_site_names_round_trip(ikea, sdf):
    assert encode_site_name(ikea) == sdf
    site = decode_site_name(sdf)
    assert site.ikea == ikea and site.sdf == sdf
    assert encode_site_name(site.ikea) == sdf


def test_site_name_fields():
    site = decode_site_name("column-base__0_90_180_270__conn_site1")
    assert (site.part, site.other, site.angles, site.index) == (
        "column",
        "base",
        (0.0, 90.0, 180.0, 270.0),
        1,
    )
    assert decode_site_name("leg3-top____conn_site4").angles == ()
    for name in furniture_names():
        for c in load_furniture(name).connections:
            assert encode_site_name(decode_site_name(c.part_site).ikea) == c.part_site
            assert c.angles == decode_site_name(c.target_site).angles


@pytest.mark.parametrize(
    "bad", ["column", "column-base,conn_site1", "a-a,,conn_site1", "a-b,x,conn_site1", "a-b,,site1"]
)
def test_encode_rejects_malformed(bad):
    with pytest.raises(ModelError, match="malformed connection-site name"):
        encode_site_name(bad)


@pytest.mark.parametrize(
    "bad",
    ["column", "a-b__conn_site1", "a-b___conn_site1", "a-b__x__conn_site1", "a-b-c____conn_site1"],
)
def test_decode_rejects_malformed(bad):
    with pytest.raises(ModelError, match="malformed connection-site name"):
        decode_site_name(bad)


def test_unknown_furniture_is_one_sentence():
    with pytest.raises(
        ModelError, match=r"unknown furniture 'sofa'; choose one of: stool, swivel_chair, table"
    ):
        load_furniture("sofa")
    with pytest.raises(ModelError, match="has no part 'wheel'"):
        load_furniture("swivel_chair").part("wheel")


def test_parts_rest_stably(world):
    context, plant_context, _ = world.contexts()
    start = {p.name: world.body(p.name).EvalPoseInWorld(plant_context) for p in world.spec.parts}
    simulator = Simulator(world.diagram, context)
    simulator.AdvanceTo(1.0)
    for p in world.spec.parts:
        X_WP = world.body(p.name).EvalPoseInWorld(plant_context)
        tilt = np.degrees(np.arccos(np.clip(X_WP.rotation().col(2)[2], -1.0, 1.0)))
        assert tilt < 5.0, (p.name, tilt)
        assert abs(X_WP.translation()[2] - start[p.name].translation()[2]) < 0.005, p.name
        assert np.linalg.norm(X_WP.translation() - start[p.name].translation()) < 0.01, p.name


def _bodies_of(world, query_object, geometry_id):
    frame_id = query_object.inspector().GetFrameId(geometry_id)
    return world.plant.GetBodyFromFrameId(frame_id).index()


def test_connected_sites_are_at_the_contact_surfaces(world):
    """Assembling every connection (site frames coincide) touches without interpenetration."""
    plant = world.plant
    _, plant_context, sg_context = world.contexts()
    for c in world.spec.connections:
        X_WT = world.frame(c.target, c.target_site).CalcPoseInWorld(plant_context)
        X_PS = world.frame(c.part, c.part_site).GetFixedPoseInBodyFrame()
        plant.SetFreeBodyPose(plant_context, world.body(c.part), X_WT @ X_PS.inverse())
    query_object = world.scene_graph.get_query_output_port().Eval(sg_context)
    table = plant.GetBodyIndices(world.work_table)[0]
    depths = [
        pair.depth
        for pair in query_object.ComputePointPairPenetration()
        if table
        not in (
            _bodies_of(world, query_object, pair.id_A),
            _bodies_of(world, query_object, pair.id_B),
        )
    ]
    assert max(depths, default=0.0) < 0.002, depths
    for c in world.spec.connections:
        ids_P = plant.GetCollisionGeometriesForBody(world.body(c.part))
        ids_T = plant.GetCollisionGeometriesForBody(world.body(c.target))
        gap = min(
            query_object.ComputeSignedDistancePairClosestPoints(a, b).distance
            for a in ids_P
            for b in ids_T
        )
        assert -0.002 < gap < 0.001, (c.part, c.target, gap)
        X_WS = world.frame(c.part, c.part_site).CalcPoseInWorld(plant_context)
        X_WT = world.frame(c.target, c.target_site).CalcPoseInWorld(plant_context)
        assert X_WS.IsNearlyEqualTo(X_WT, 1e-9)
        # The target's site z axis points world-up at rest, as the convention demands.
        if world.spec.part(c.target).fixed:
            assert X_WT.rotation().col(2)[2] > 0.999


def _chord(query_object, ids, p0, u, step=5e-4):
    """[m] distance from the interior point p0 along u to the surface of the geometries `ids`."""

    def phi(t):
        p = p0 + t * u
        return min(
            d.distance for d in query_object.ComputeSignedDistanceToPoint(p) if d.id_G in ids
        )

    assert phi(0.0) < 0.0, "the grasp point must lie inside the part"
    t = 0.0
    while phi(t + step) < 0.0:
        t += step
    lo, hi = t, t + step
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if phi(mid) < 0.0 else (lo, mid)
    return 0.5 * (lo + hi)


def test_grasp_frames_point_down_and_fit_the_fingers(world):
    _, plant_context, sg_context = world.contexts()
    query_object = world.scene_graph.get_query_output_port().Eval(sg_context)
    for p in world.spec.free_parts:
        X_WG = world.frame(p.name, GRASP_FRAME).CalcPoseInWorld(plant_context)
        R_WG = X_WG.rotation().matrix()
        assert R_WG[:, 2] @ [0.0, 0.0, 1.0] < -0.999, p.name
        ids = set(world.plant.GetCollisionGeometriesForBody(world.body(p.name)))
        y = R_WG[:, 1]
        width = _chord(query_object, ids, X_WG.translation(), y) + _chord(
            query_object, ids, X_WG.translation(), -y
        )
        assert FINGER_GAP[0] < width < FINGER_GAP[1], (p.name, width)
        # Fingers centred: the grasp point is midway across the pinched width.
        assert abs(_chord(query_object, ids, X_WG.translation(), y) - width / 2) < 1e-4


def test_grasp_rotation_is_top_down_for_any_yaw(world):
    """A yawed rest pose keeps the grasp z world-down (placement sets only x, y and yaw)."""
    _, plant_context, _ = world.contexts()
    for p in world.spec.free_parts:
        X_WP = RigidTransform(RollPitchYaw(0, 0, 0.7), [0.0, 0.0, WORK_TABLE_HEIGHT])
        world.plant.SetFreeBodyPose(plant_context, world.body(p.name), X_WP)
        X_WG = world.frame(p.name, GRASP_FRAME).CalcPoseInWorld(plant_context)
        assert X_WG.rotation().col(2)[2] < -0.999


@pytest.mark.parametrize("size", [WORK_TABLE_SIZE, (0.6, 1.2)])
def test_the_work_table_is_generated_at_its_size_with_its_top_at_the_model_frame(size):
    plant = MultibodyPlant(time_step=0.0)
    scene_graph = SceneGraph()
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    (table,) = make_parser(plant).AddModelsFromString(work_table_sdf(size), "sdf")
    plant.Finalize()
    inspector = scene_graph.model_inspector()
    body = plant.GetBodyByName("work_table", table)
    boxes = {}
    for g in plant.GetCollisionGeometriesForBody(body):
        shape, X = inspector.GetShape(g), inspector.GetPoseInFrame(g)
        half = np.array([shape.width(), shape.depth(), shape.height()]) / 2
        boxes[inspector.GetName(g).split("::")[-1]] = (
            X.translation() - half,
            X.translation() + half,
        )
    lo, hi = boxes.pop("top_collision")
    assert np.allclose(hi - lo, [*size, 0.04]) and np.allclose(hi, [size[0] / 2, size[1] / 2, 0])
    assert len(boxes) == 4  # the legs: under the top, standing on the floor
    for leg_lo, leg_hi in boxes.values():
        assert np.all(leg_lo[:2] >= lo[:2]) and np.all(leg_hi[:2] <= hi[:2])
        assert leg_lo[2] == pytest.approx(-WORK_TABLE_HEIGHT) and leg_hi[2] <= lo[2] + 1e-9
