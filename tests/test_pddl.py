"""Symbolic planning with pyperplan, run for real, on stand-in furniture specs."""

import logging
import statistics
import sys
import textwrap
from dataclasses import dataclass
from importlib import resources

import numpy as np
import pytest

from ccb.basis import CausalControlBasis, default_basis
from ccb.errors import PlanningError
from ccb.models.furniture import load_furniture
from ccb.pddl import (
    HEURISTICS,
    SEARCHES,
    Action,
    _Connection,
    _Furniture,
    _Part,
    connect_actions,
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
        domain_pddl().replace("(and (hand-empty)", "(and (not (holding ?obj)) (hand-empty)"),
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


# ---- the domain generated from the basis --------------------------------------------------

# The hand-written ccb/data/assembly_domain.pddl that the generated domain replaced, verbatim:
# the reference the generated domain must plan exactly as.
HAND_WRITTEN_DOMAIN = """\
; Furniture assembly by a one-handed robot, in STRIPS with typing (what pyperplan 2.1 reads).
; Parts are picked up one at a time and connected by insert or screw; connecting releases
; the part. A part may be connected only onto a grounded target: a fixed jig on the work
; table, or a part already connected to something grounded (so the column goes in before
; the seat). STRIPS has no negation, so "free" is the positive fact on-table.
(define (domain assembly)
  (:requirements :strips :typing)
  (:types part)
  (:predicates
    (hand-empty)
    (holding ?p - part)
    (on-table ?p - part)              ; free: loose on the table, not held, not connected
    (grounded ?p - part)              ; fixed, or connected to something grounded
    (connected ?p - part ?t - part)
    (can-insert ?p - part ?t - part)  ; static: the furniture's connection graph
    (can-screw ?p - part ?t - part))  ; static: the furniture's connection graph

  (:action pick-up
    :parameters (?p - part)
    :precondition (and (hand-empty) (on-table ?p))
    :effect (and (holding ?p) (not (hand-empty)) (not (on-table ?p))))

  (:action insert
    :parameters (?p - part ?t - part)
    :precondition (and (holding ?p) (can-insert ?p ?t) (grounded ?t))
    :effect (and (connected ?p ?t) (grounded ?p) (hand-empty) (not (holding ?p))))

  (:action screw
    :parameters (?p - part ?t - part)
    :precondition (and (holding ?p) (can-screw ?p ?t) (grounded ?t))
    :effect (and (connected ?p ?t) (grounded ?p) (hand-empty) (not (holding ?p)))))
"""

PLANNERS = [(h, s) for s in SEARCHES for h in (["hff"] if s in ("bfs", "ids") else HEURISTICS)]
CHAIR_MODEL, TABLE_MODEL = load_furniture("swivel_chair"), load_furniture("table")
SCENES = {
    "chair": (CHAIR, {}),
    "chair model": (CHAIR_MODEL, {}),
    "table": (TABLE, {}),
    "table model": (TABLE_MODEL, {}),
    "table_1": (generated_table(1), {}),
    "table_3": (generated_table(3), {}),
    "table_6": (generated_table(6), {}),
    "chair, column goal": (CHAIR, {"goal": [("column", "base")]}),
    "chair, column in": (CHAIR, {"connected": [("column", "base")]}),
    "chair, column in, seat held": (CHAIR, {"connected": [("column", "base")], "holding": "seat"}),
    "chair, column held": (CHAIR, {"holding": "column"}),
    "chair, seat held": (CHAIR, {"holding": "seat"}),  # unreachable: the hand is full
    "chair, seat onto base": (CHAIR, {"goal": [("seat", "base")]}),  # unreachable
    "table, two in, one held": (
        TABLE, {"connected": [("leg0", "top"), ("leg1", "top")], "holding": "leg2"}
    ),
    "table, one leg": (TABLE, {"goal": [("leg3", "top")], "holding": "leg1"}),
    "table, done": (TABLE, {"connected": [(f"leg{i}", "top") for i in range(4)]}),
}  # fmt: skip


def outcome(domain, problem, heuristic, search):
    """The plan's actions, or the refusal when there is none."""
    try:
        return plan_pddl(domain, problem, heuristic, search).actions
    except PlanningError as e:
        return str(e)


@pytest.mark.parametrize("scene", SCENES)
def test_the_generated_domain_plans_as_the_hand_written_one(scene):
    spec, kwargs = SCENES[scene]
    problem = problem_pddl(spec, **kwargs)
    generated = domain_pddl()
    for heuristic, search in PLANNERS:
        want = outcome(HAND_WRITTEN_DOMAIN, problem, heuristic, search)
        assert outcome(generated, problem, heuristic, search) == want, (heuristic, search)
    if scene == "chair":  # plan() is the generated domain
        assert plan(spec).actions == plan_pddl(HAND_WRITTEN_DOMAIN, problem).actions


def test_the_generated_domain_states_the_hand_written_actions():
    text = domain_pddl()
    assert text == domain_pddl(default_basis())
    assert default_basis().hash[:12] in text.splitlines()[0]
    assert connect_actions() == ("insert", "screw")
    pick_up, insert = text.split("(:action ")[1:3]
    assert "(and (hand-empty) (on-table ?obj))" in pick_up
    assert "(and (holding ?obj) (not (hand-empty)) (not (on-table ?obj))))" in pick_up
    # at-pose(?obj, ready) is the action's own (after move ready); screwed(?obj, ?theta) is
    # about an angle, no part: neither is PDDL.
    assert "at-pose" not in text and "screwed" not in text and "?theta" not in text
    assert "(and (holding ?obj) (grounded ?target) (can-insert ?obj ?target))" in insert
    assert "(grounded ?obj) (hand-empty) (not (holding ?obj))" in insert
    assert not list(resources.files("ccb").joinpath("data").glob("*.pddl"))


PLACE = """\
  place:
    connect: true
    preconditions: ["holding(?obj)", "at-pose(?obj, ready)"]
    controllers: [pos, rot]
    effects: ["placed(?obj, ?target)"]
"""
PLACE_STEPS = """\
  place:
    params: [obj, target]
    steps: [{move: ready}, compose, connect, gripper_open]
"""
SHELF = _Furniture(
    "shelf",
    (_Part("rack", True), _Part("box", False), _Part("peg", False)),
    (
        _Connection("box", "rack", "place", "box-rack,site", "rack-box,site"),
        _Connection("peg", "box", "insert", "peg-box,site", "box-peg,site"),
    ),
)


def shipped_plus(tmp_path, causal: str, temporal: str) -> CausalControlBasis:
    """The shipped basis YAML with more causal and temporal graphs (each section's last),
    read from a file."""
    text = resources.files("ccb").joinpath("data/furniture_basis.yaml").read_text("utf-8")
    text = text.replace("\ntemporal_graphs:", f"{causal}\ntemporal_graphs:") + temporal
    path = tmp_path / "basis.yaml"
    path.write_text(text, encoding="utf-8")
    return CausalControlBasis.from_yaml(path)


def test_a_connect_action_added_to_the_basis_is_plannable(tmp_path):
    basis = shipped_plus(tmp_path, PLACE, PLACE_STEPS)
    assert connect_actions(basis) == ("insert", "screw", "place")
    text = domain_pddl(basis)
    assert "(:action place" in text and "(can-place ?obj - part ?target - part)" in text
    assert "(placed ?obj ?target)" in text  # the causal graph's effect, on two parts
    assert strs(plan(SHELF, basis=basis)) == [
        "(pick-up box)",
        "(place box rack)",  # the connect step grounds the box: the peg goes in after
        "(pick-up peg)",
        "(insert peg box)",
    ]
    assert (
        strs(plan(SHELF, connected=[("box", "rack")], basis=basis))
        == strs(plan(SHELF, basis=basis))[2:]
    )
    # The shipped actions plan as before in the larger domain.
    assert strs(plan(CHAIR, basis=basis)) == strs(plan(CHAIR))
    with pytest.raises(
        PlanningError, match=r"action 'place', not a connect action of the basis \(insert, screw\)"
    ):
        plan(SHELF)


def test_releasing_a_part_nothing_joined_puts_it_on_the_table(tmp_path):
    causal = '  put-down: {controllers: [pos], preconditions: ["holding(?obj)"]}\n'
    temporal = "  put-down: {params: [obj], steps: [compose, gripper_open]}\n"
    text = domain_pddl(shipped_plus(tmp_path, causal, temporal))
    put_down = text.split("(:action put-down")[1].split("(:action")[0]
    assert ":precondition (and (holding ?obj))" in put_down
    assert ":effect (and (hand-empty) (on-table ?obj) (not (holding ?obj))))" in put_down
    assert strs(plan(CHAIR, basis=shipped_plus(tmp_path, causal, temporal), holding="seat")) == [
        "(put-down seat)", *strs(plan(CHAIR)),
    ]  # fmt: skip


def unplannable(
    causal: str,
    steps: str = "[{move: ready}, compose, connect, gripper_open]",
    params: str = "[obj, target]",
    extra: str = "",
) -> CausalControlBasis:
    """A small basis: one connect action `join` with the given causal graph and steps."""
    return CausalControlBasis.from_yaml(textwrap.dedent(f"""\
        controllers:
          pos: {{kind: pos, tolerance: 0.005}}
        causal_graphs:
          join: {{connect: true, controllers: [pos], {causal}}}
        temporal_graphs:
          join: {{params: {params}, steps: {steps}}}
        """) + extra)  # fmt: skip


@pytest.mark.parametrize(
    ("basis", "message"),
    [
        (unplannable('preconditions: ["at-pose(?obj, ready)"]', "[compose, connect]"),
         "needs at-pose(?obj, ready), which no earlier step establishes and which PDDL "
         "cannot state: 'ready' is not a parameter of action 'join'"),
        (unplannable('preconditions: ["near(?obj, ?goal)"]'), "'?goal' is not a parameter"),
        (unplannable('preconditions: ["holding(?obj, ?target)"]'),
         "Predicate 'holding' has 2 arguments in action 'join' and 1 elsewhere"),
        (unplannable('preconditions: ["hand-empty"]', "[gripper_close, compose]"),
         "Step 2 (compose) of action 'join' (causal graph 'join') needs hand-empty, which an "
         "earlier step undoes"),
        (unplannable('effects: ["not(?obj)"]'), "Predicate 'not' of action 'join' cannot be"),
        (unplannable('effects: ["_seen(?obj)"]'), "Predicate '_seen' of action 'join' cannot"),
        (unplannable('effects: ["Aligned(?obj, ?target)", "aligned(?obj, ?target)"]'),
         "predicates include 'Aligned' and 'aligned', which differ only in case"),
        (unplannable("effects: []", params="[obj, OBJ]"),
         "'obj' and 'OBJ', which differ only in case"),
        (unplannable("effects: []", params="[obj]"),
         "Step 3 (connect) of action 'join' acts on a second parameter (the target), which "
         "action 'join' lacks"),
        (unplannable("effects: []", params="[]"), "acts on a parameter (the object)"),
        (unplannable("effects: []", "[{action: _carry}, compose, connect]",
                     extra="  _carry: {params: [obj], steps: [gripper_close]}\n"),
         "The name of action '_carry' cannot be written in PDDL"),
        (unplannable("effects: []", "[{action: carry}, compose, connect]",
                     extra="  carry: {params: [part], steps: [gripper_close]}\n"),
         "Step 1 (action carry) of action 'join' runs 'carry', whose parameter 'part' is not "
         "one of action 'join''s"),
        (CausalControlBasis.from_yaml("controllers: {pos: {tolerance: 0.005}}"),
         "The basis has no temporal graphs"),
        ("not a basis", "generated from a CausalControlBasis, not 'not a basis'"),
    ],
)  # fmt: skip
def test_a_basis_pddl_cannot_state_is_one_sentence(basis, message):
    for attempt in (lambda: domain_pddl(basis), lambda: plan(CHAIR, basis=basis)):
        with pytest.raises(PlanningError) as info:
            attempt()
        assert message in str(info.value) and "\n" not in str(info.value)


def test_a_sub_action_runs_in_place():
    basis = unplannable(
        'preconditions: ["holding(?obj)"]',
        "[{action: grab}, {move: ready}, compose, connect, gripper_open]",
        extra="  grab: {params: [obj], steps: [gripper_open, gripper_close]}\n",
    )
    text = domain_pddl(basis)
    join = text.split("(:action join")[1].split("(:action")[0]
    # holding(?obj) is grab's doing, inside the action: join starts from a free part.
    assert "(and (hand-empty) (on-table ?obj) (grounded ?target) (can-join ?obj ?target))" in join
    assert connect_actions(basis) == ("join",)  # grab joins nothing
    spec = _Furniture("pair", (_Part("a", True), _Part("b", False)),
                      (_Connection("b", "a", "join", "b,s", "a,s"),))  # fmt: skip
    assert strs(plan(spec, basis=basis)) == ["(join b a)"]
