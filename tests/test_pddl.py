"""Symbolic planning with pyperplan, run for real, on stand-in furniture specs."""

import logging
import statistics
import sys
from dataclasses import dataclass

import numpy as np
import pytest

from ccb.errors import PlanningError
from ccb.pddl import (
    Action,
    domain_pddl,
    generated_table,
    infer_goal,
    load_goal_scene,
    plan,
    plan_pddl,
    problem_pddl,
)


@dataclass(frozen=True)
class Part:
    name: str
    fixed: bool = False


@dataclass(frozen=True)
class Connection:
    part: str
    target: str
    action: str
    part_site: str
    target_site: str


@dataclass(frozen=True)
class Spec:
    name: str
    parts: tuple
    connections: tuple


CHAIR = Spec(
    "swivel_chair",
    (Part("base", fixed=True), Part("column"), Part("seat")),
    (
        Connection("column", "base", "insert", "column-base,conn_site1", "base-column,conn_site1"),
        Connection("seat", "column", "insert", "seat-column,conn_site1", "column-seat,conn_site2"),
    ),
)
TABLE = Spec(
    "table",
    (Part("top", fixed=True), *(Part(f"leg{i}") for i in range(4))),
    tuple(
        Connection(f"leg{i}", "top", "screw", f"leg{i}-top,site", f"top-leg{i},site")
        for i in range(4)
    ),
)


def strs(p):
    return [str(a) for a in p.actions]


def test_chair_plan_puts_the_column_in_before_the_seat():
    p = plan(CHAIR)
    steps = strs(p)
    assert steps == [
        "(pick-up column)",
        "(insert column base)",
        "(pick-up seat)",
        "(insert seat column)",
    ]
    assert steps.index("(insert column base)") < steps.index("(pick-up seat)")
    assert p.actions[1] == Action("insert", ("column", "base"))
    assert p.planning_s > 0


def test_table_plan_alternates_pick_up_and_screw():
    actions = plan(TABLE).actions
    assert [a.name for a in actions] == ["pick-up", "screw"] * 4
    for pick, screw in zip(actions[::2], actions[1::2], strict=True):
        assert screw.args == (pick.args[0], "top")
    assert sorted(a.args[0] for a in actions[1::2]) == [f"leg{i}" for i in range(4)]


def test_partial_goal_and_scene_state():
    assert strs(plan(CHAIR, goal=[("column", "base")])) == [
        "(pick-up column)",
        "(insert column base)",
    ]
    assert strs(plan(CHAIR, connected=[("column", "base")], holding="seat")) == [
        "(insert seat column)"
    ]
    assert plan(CHAIR, goal=[("column", "base")], connected=[("column", "base")]).actions == ()


def test_problem_lists_scene_and_connection_graph():
    text = problem_pddl(CHAIR, connected=[("column", "base")])
    for fact in ("(can-insert seat column)", "(connected column base)", "(grounded column)"):
        assert fact in text
    assert "(on-table column)" not in text and "(on-table base)" not in text
    assert "(on-table seat)" in text and "(hand-empty)" in text
    assert "(define (domain assembly)" in domain_pddl()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"goal": [("column", "sofa")]},
        {"connected": [("stool", "base")]},
        {"holding": "armrest"},
        {"holding": "base"},
    ],
)
def test_unknown_or_impossible_parts_are_rejected(kwargs):
    with pytest.raises(PlanningError):
        plan(CHAIR, **kwargs)


def test_unsolvable_goal_is_a_planning_error():
    with pytest.raises(PlanningError, match="the goal cannot be reached"):
        plan(CHAIR, goal=[("seat", "base")])  # not in the connection graph
    with pytest.raises(PlanningError, match="the goal cannot be reached"):
        plan(CHAIR, holding="seat")  # the one hand holds the seat, the column is not in yet


@pytest.mark.parametrize(
    "domain",
    [
        "(define (domain assembly)",  # unbalanced
        "(define (domain assembly) (:predicates (p ?x - widget)))",  # unknown type
        "",
        domain_pddl().replace(":action insert", ":actoin insert"),
        domain_pddl().replace("(and (hand-empty)", "(and (not (holding ?p)) (hand-empty)"),
    ],
)
def test_malformed_pddl_is_a_planning_error_not_an_exit(domain):
    with pytest.raises(PlanningError, match="pyperplan rejected"):
        plan_pddl(domain, problem_pddl(CHAIR))


def test_pyperplan_exiting_is_a_planning_error(monkeypatch):
    monkeypatch.setattr("ccb.pddl.grounding.ground", lambda problem: sys.exit(1))
    with pytest.raises(PlanningError, match="pyperplan rejected"):
        plan(CHAIR)


def test_unknown_planner_options_are_rejected():
    with pytest.raises(PlanningError):
        plan(CHAIR, heuristic="magic")
    with pytest.raises(PlanningError):
        plan(CHAIR, search="magic")
    assert len(plan(CHAIR, heuristic="lmcut", search="gbf").actions) == 4
    assert len(plan(CHAIR, search="bfs").actions) == 4


def test_planning_is_quiet(capsys, caplog):
    with caplog.at_level(logging.DEBUG):
        plan(CHAIR)
    assert not [r for r in caplog.records if "pyperplan" in r.pathname]
    assert capsys.readouterr().out == ""


def pose(xyz=(0.0, 0.0, 0.0), tilt=0.0):
    """A 4x4 pose at xyz, rotated by tilt [rad] about x."""
    X = np.eye(4)
    c, s = np.cos(tilt), np.sin(tilt)
    X[:3, :3] = [[1, 0, 0], [0, c, -s], [0, s, c]]
    X[:3, 3] = xyz
    return X


P_BASE, P_TOP = np.array([0.1, 0.2, 0.3]), np.array([0.1, 0.2, 0.44])  # [m]


def chair_sites(column_bottom, seat_bottom):
    """Chair site poses: the base site and column top at rest, the two moving sites given."""
    column_base, seat_column = CHAIR.connections
    return {
        ("base", column_base.target_site): pose(P_BASE),
        ("column", column_base.part_site): column_bottom,
        ("column", seat_column.target_site): pose(P_TOP),
        ("seat", seat_column.part_site): seat_bottom,
    }


def test_infer_goal_from_coincident_site_frames():
    assembled = chair_sites(pose(P_BASE), pose(P_TOP))
    assert infer_goal(CHAIR, assembled) == (("column", "base"), ("seat", "column"))
    offset = chair_sites(pose(P_BASE + [0.01, 0, 0]), pose(P_TOP))  # 1 cm off
    assert infer_goal(CHAIR, offset) == (("seat", "column"),)
    tilted = chair_sites(pose(P_BASE), pose(P_TOP, tilt=0.2))  # 0.2 rad off
    assert infer_goal(CHAIR, tilted) == (("column", "base"),)
    spun = chair_sites(pose(P_BASE), pose(P_TOP) @ np.diag([-1, -1, 1, 1]))  # about z: allowed
    assert len(infer_goal(CHAIR, spun)) == 2
    assert strs(plan(CHAIR, goal=infer_goal(CHAIR, tilted))) == strs(plan(CHAIR))[:2]


def test_infer_goal_names_a_part_with_missing_sites():
    sites = chair_sites(pose(), pose())
    del sites["seat", CHAIR.connections[1].part_site]
    with pytest.raises(PlanningError, match="seat"):
        infer_goal(CHAIR, sites)


def test_load_goal_scene(tmp_path):
    path = tmp_path / "goal.yaml"
    path.write_text(
        "furniture: swivel_chair\n"
        "parts:\n"
        "  base: {xyz: [0.5, 0, 0.8], rpy: [0, 0, 0]}\n"
        "  column: {xyz: [0.5, 0, 0.95], rpy: [0, 0, 1.5707963267948966]}\n"
    )
    poses = load_goal_scene(path)
    assert set(poses) == {"base", "column"}
    np.testing.assert_allclose(poses["base"], pose((0.5, 0, 0.8)))
    np.testing.assert_allclose(poses["column"][:3, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(poses["column"][:3, 3], [0.5, 0, 0.95])


@pytest.mark.parametrize(
    "text",
    [
        "furniture: [unclosed\n",
        "parts: {base: {xyz: [0, 0, 0], rpy: [0, 0, 0]}}\n",
        "furniture: chair\nparts: {base: {xyz: [0, 0, 0]}}\n",
        "furniture: chair\nparts: {base: {xyz: [0, zero, 0], rpy: [0, 0, 0]}}\n",
        "furniture: chair\nparts: {base: {xyz: [0, 0], rpy: [0, 0, 0]}}\n",
        "furniture: chair\nparts: {}\n",
        "- just a list\n",
    ],
)
def test_malformed_goal_scene_is_a_planning_error(tmp_path, text):
    path = tmp_path / "goal.yaml"
    path.write_text(text)
    with pytest.raises(PlanningError):
        load_goal_scene(path)
    with pytest.raises(PlanningError):
        load_goal_scene(tmp_path / "missing.yaml")


def test_generated_table_16_plans_and_is_timed():
    spec = generated_table(16)
    assert spec.name == "table_16" and len(spec.connections) == 16
    runs = [plan(spec) for _ in range(3)]
    assert all(len(p.actions) == 32 for p in runs)
    assert {a.args[0] for a in runs[0].actions} == {f"leg{i}" for i in range(16)}
    print(f"table_16 planning_s median {statistics.median(p.planning_s for p in runs):.4f}")
    with pytest.raises(PlanningError):
        generated_table(0)
