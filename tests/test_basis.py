"""The causal control basis: validation, YAML, action spaces, fingerprint and DOT."""

import pickle
import textwrap

import pytest

from ccb.basis import (
    CausalControlBasis,
    CausalGraph,
    ControllerSpec,
    Step,
    TemporalGraph,
    default_basis,
    to_dot,
)
from ccb.composition import Composition
from ccb.errors import BasisError, CcbError


def spec(name, tol=0.01, **kw):
    return ControllerSpec(name, kw.pop("kind", name), tol, **kw)


PHI = (spec("pos"), spec("rot"), spec("screw"))
from_yaml = CausalControlBasis.from_yaml


def basis(causal=(), temporal=(), controllers=PHI):
    return CausalControlBasis(controllers, tuple(causal), tuple(temporal))


def action(name, *steps, params=("obj",)):
    steps = tuple(Step(*s) if isinstance(s, tuple) else Step(s) for s in steps)
    return TemporalGraph(name, params, steps)


def fails(match, build, *args):
    """``build(*args)`` raises a BasisError (a CcbError) whose message matches."""
    with pytest.raises(BasisError, match=match) as info:
        build(*args)
    assert issubclass(info.type, CcbError)
    return str(info.value)


# ---- the default furniture basis --------------------------------------------------------


def test_default_basis_follows_the_paper():
    b = default_basis()
    assert b.controller_names == ("pose", "pos", "rot", "screw", "escape")  # escape: ours
    assert b.controller("pos").tolerance == 0.005
    assert b.controller("screw").params["theta"] == pytest.approx(1.5708)
    assert b.connect_actions == ("insert", "screw")
    assert b.causal("insert").controllers == ("pos", "rot")
    assert b.causal("screw").controllers == ("pos", "rot", "screw")
    assert "connected(?obj, ?target)" in b.causal("insert").effects
    assert "holding(?obj)" in b.causal("screw").preconditions
    pick = b.temporal("pick-up")
    assert [s.text for s in pick.steps] == [
        "gripper_open",
        "move pre_grasp",
        "move grasp",
        "gripper_close",
        "move post_grasp",
    ]
    for name in ("insert", "screw"):
        graph = b.temporal(name)
        assert graph.params == ("obj", "target")
        assert [s.kind for s in graph.steps] == ["move", "compose", "connect", "gripper_open"]
        assert b.slot_graph(name).name == name


def test_action_space_counts():
    b = default_basis()
    assert len(b.action_space("insert")) == 2
    assert len(b.action_space("screw")) == 6
    # Φ's five controllers (the paper's four and the escape), subsets of at most four
    assert len(b.action_space()) == 5 + 20 + 60 + 120
    assert len(set(b.action_space())) == 205


def test_recovery_space_is_the_escape_then_each_composition():
    b = default_basis()
    assert b.escape_of("insert") == b.escape_of("screw") == "escape"
    chains = b.recovery_space("insert")
    assert [c.label for c in chains] == [f"escape → {c.label}" for c in b.action_space("insert")]
    assert all(c.stages[0] == Composition(("escape",)) for c in chains)
    assert len(b.recovery_space("screw")) == 6
    assert b.controller("escape").kind == "ready"


def test_an_escape_must_be_another_known_controller_of_a_connect():
    text = default_basis().to_yaml()
    assert "    escape: escape\n" in text

    def edited(line):
        return lambda: from_yaml(text.replace("    escape: escape\n", line, 1))

    fails(r"unknown controller 'nope'", edited("    escape: nope\n"))
    fails(r"one of its own controllers", edited("    escape: pos\n"))
    bare = text.replace("    escape: escape\n", "")
    assert from_yaml(bare).recovery_space("insert") == ()
    assert from_yaml(bare).hash != default_basis().hash


def test_action_space_is_the_permutations_in_a_fixed_order():
    b = default_basis()
    insert = b.action_space("insert")
    assert {c.label for c in insert} == {"pos ◁ rot", "rot ◁ pos"}
    assert all(isinstance(c, Composition) for c in insert)
    assert insert == default_basis().action_space("insert")
    assert {frozenset(c.priority) for c in b.action_space("screw")} == {
        frozenset({"pos", "rot", "screw"})
    }
    assert b.action_space("phi-pos") == (Composition(("pos",)),)  # a causal graph name
    assert [len(c) for c in b.action_space()] == sorted(len(c) for c in b.action_space())


def test_action_space_refuses_unknown_action_and_actions_without_a_slot():
    b = default_basis()
    fails(r"unknown action 'fly'", lambda: b.action_space("fly"))
    fails(r"action 'pick-up' has no composition slot", lambda: b.action_space("pick-up"))


def test_general_basis_action_space_without_actions():
    assert len(basis().action_space()) == 3 + 6 + 6


def test_lookups_name_the_unknown():
    b = default_basis()
    assert b.temporal("insert").action == "insert"
    fails(r"unknown controller 'grip'", lambda: b.controller("grip"))
    fails(r"unknown causal graph 'x'", lambda: b.causal("x"))
    fails(r"unknown action 'x'", lambda: b.temporal("x"))


def test_kinds_are_what_implementations_must_provide():
    assert default_basis().kinds == {"pose", "pos", "rot", "screw", "ready"}
    assert basis(controllers=[spec("fine", kind="pos")]).kinds == {"pos"}


# ---- YAML round trip and the fingerprint -------------------------------------------------


def test_yaml_round_trip_is_equal_with_the_same_hash():
    b = default_basis()
    again = CausalControlBasis.from_yaml(b.to_yaml())
    assert again == b
    assert again.hash == b.hash == b.fingerprint()
    assert len(b.hash) == 64 and int(b.hash, 16) >= 0


def test_from_yaml_reads_a_path(tmp_path):
    path = tmp_path / "b.yaml"
    path.write_text(default_basis().to_yaml(), encoding="utf-8")
    assert CausalControlBasis.from_yaml(path) == default_basis()
    assert CausalControlBasis.from_yaml(str(path)) == default_basis()


def test_hash_tracks_meaning_not_documentation():
    b = default_basis()
    text = b.to_yaml()
    retuned = CausalControlBasis.from_yaml(
        text.replace("tolerance: 0.05\n", "tolerance: 0.06\n", 1)
    )
    assert retuned.hash != b.hash
    redocumented = CausalControlBasis.from_yaml(text.replace("put the object", "move the object"))
    assert redocumented.hash == b.hash
    reordered = basis(controllers=PHI[::-1])
    assert reordered.hash != basis().hash  # order decides the action-space order


def test_python_and_yaml_agree():
    b = basis(
        [CausalGraph("join", ["holding(?obj)"], ["pos", "rot"], ["connected(?obj,?t)"], True)],
        [action("join", ("move", "ready"), "compose", "connect", "gripper_open")],
    )
    text = """
    controllers:
      pos: {tolerance: 0.01}
      rot: {tolerance: 0.01}
      screw: {tolerance: 0.01}
    causal_graphs:
      join: {connect: true, preconditions: ["holding(?obj)"], controllers: [pos, rot],
             effects: ["connected( ?obj , ?t )"]}
    temporal_graphs:
      join: {params: [obj], steps: [{move: ready}, compose, connect, gripper_open]}
    """
    assert CausalControlBasis.from_yaml(textwrap.dedent(text)) == b
    assert b.causal("join").effects == ("connected(?obj, ?t)",)  # canonical spelling


def test_basis_pickles_for_worker_processes():
    b = default_basis()
    again = pickle.loads(pickle.dumps(b))
    assert again == b and again.hash == b.hash


# ---- validation: one fault per test -------------------------------------------------------


def test_unknown_controller_in_a_causal_graph():
    msg = fails(
        r"causal graph 'go' names unknown controller 'grip'",
        lambda: basis([CausalGraph("go", (), ("pos", "grip"), ("at(?obj)",))]),
    )
    assert msg.endswith(".")


def test_unknown_controller_in_a_step():
    fails(
        r"step 2 \('controller'\) of temporal graph 'turn' names unknown controller 'wrench'",
        lambda: basis(temporal=[action("turn", ("move", "ready"), ("controller", "wrench"))]),
    )


def test_move_step_without_target():
    fails(
        r"step 1 \('move'\) of temporal graph 'go' names nothing; a 'move' step needs a target",
        lambda: basis(temporal=[action("go", "move")]),
    )


def test_controller_step_without_name():
    fails(
        r"step 1 \('controller'\) of temporal graph 'go' names nothing",
        lambda: basis(temporal=[action("go", "controller")]),
    )


def test_compose_step_without_a_causal_graph():
    fails(
        r"step 1 \('compose'\) of temporal graph 'go' names nothing: there is no causal graph 'go'",
        lambda: basis(temporal=[action("go", "compose")]),
    )


def test_sub_action_step_names_an_unknown_action():
    fails(
        r"names unknown action 'fetch'", lambda: basis(temporal=[action("go", ("action", "fetch"))])
    )


def test_gripper_step_takes_no_target():
    fails(
        r"step 1 \('gripper_open'\) of temporal graph 'go' takes no target, got 'wide'",
        lambda: basis(temporal=[action("go", ("gripper_open", "wide"))]),
    )


def test_unknown_step_kind():
    fails(r"step kind 'jump' is unknown", lambda: Step("jump"))


def test_temporal_graph_without_steps():
    fails(r"temporal graph 'idle' has no steps", lambda: basis(temporal=[action("idle")]))


def test_two_compose_steps():
    cg = CausalGraph("go", (), ("pos", "rot"), ("at(?obj)",), True)
    fails(
        r"temporal graph 'go' has more than one compose step",
        lambda: basis([cg], [action("go", "compose", "compose")]),
    )


def test_cycle_of_sub_actions():
    a = action("assemble", ("action", "fetch"), "gripper_open")
    b = action("fetch", "gripper_close", ("action", "assemble"))
    fails(
        r"temporal graphs form a cycle of sub-actions: assemble → fetch → assemble",
        lambda: basis(temporal=[a, b]),
    )


def test_action_that_calls_itself():
    fails(
        r"cycle of sub-actions: loop → loop",
        lambda: basis(temporal=[action("loop", ("action", "loop"))]),
    )


def test_sub_actions_without_a_cycle_are_fine():
    pick = action("pick", "gripper_open", ("move", "grasp"), "gripper_close")
    tidy = action("tidy", ("action", "pick"), ("move", "ready"), ("action", "pick"))
    assert basis(temporal=[tidy, pick]).temporal("tidy").steps[0].target == "pick"


def test_precondition_only_produced_by_itself():
    cg = CausalGraph(
        "join", ("holding(?obj)", "connected(?obj, ?t)"), ("pos",), ("connected(?obj, ?t)",), True
    )
    fails(
        r"causal graph 'join' can never be enacted: .* cycle of causal graphs \(join → join\)",
        lambda: basis([cg]),
    )


def test_precondition_cycle_through_two_graphs():
    a = CausalGraph("a", ("q(?x)",), ("pos",), ("p(?x)",))
    b = CausalGraph("b", ("p(?x)",), ("rot",), ("q(?x)",))
    fails(r"can never be enacted: .*\(a → b → a\)", lambda: basis([a, b]))


def test_a_cycle_with_another_way_in_is_fine():
    a = CausalGraph("a", ("q(?x)",), ("pos",), ("p(?x)",))
    b = CausalGraph("b", ("p(?x)",), ("rot",), ("q(?x)",))
    seed = CausalGraph("seed", ("holding(?x)",), ("screw",), ("p(?x)",))  # holding is external
    assert len(basis([a, b, seed]).causal_graphs) == 3


def test_connect_action_without_controllers():
    fails(
        r"connect action 'insert' names no controllers; it needs at least one",
        lambda: basis([CausalGraph("insert", ("holding(?obj)",), (), ("connected(?obj)",), True)]),
    )


def test_causal_graph_repeating_a_controller():
    fails(r"repeats a controller", lambda: basis([CausalGraph("g", (), ("pos", "pos"), ())]))


def test_causal_graph_with_too_many_controllers():
    phi = tuple(spec(f"c{i}") for i in range(5))
    g = CausalGraph("g", (), tuple(c.name for c in phi), (), True)
    fails(r"'g' has 5 controllers; at most 4 compose", lambda: basis([g], controllers=phi))


def test_duplicate_controller_names():
    fails(r"duplicate controller name 'pos'", lambda: basis(controllers=[spec("pos"), spec("pos")]))


def test_duplicate_causal_graph_names():
    g = CausalGraph("g", (), ("pos",), ())
    fails(r"duplicate causal graph name 'g'", lambda: basis([g, g]))


def test_duplicate_action_names():
    a = action("go", "gripper_open")
    fails(r"duplicate action name 'go'", lambda: basis(temporal=[a, a]))


def test_no_controllers():
    fails(r"the basis has no controllers", lambda: basis(controllers=()))


def test_controller_name_must_be_an_identifier():
    fails(r"a controller name must be an identifier, got 'fine-pos'", lambda: spec("fine-pos"))


@pytest.mark.parametrize("tol", [0, -0.1, float("inf"), float("nan"), True])
def test_tolerance_must_be_positive(tol):
    fails(r"the tolerance of controller 'pos' must be a positive number", lambda: spec("pos", tol))


def test_predicates_must_look_like_predicates():
    fails(
        r"must be a predicate like 'holding\(\?obj\)', got 'holding\(\?obj'",
        lambda: CausalGraph("g", ("holding(?obj",), ("pos",), ()),
    )


def test_params_must_be_serialisable():
    fails(r"params of controller 'pos' must be plain", lambda: spec("pos", params={"f": object()}))


# ---- malformed YAML -------------------------------------------------------------------------

GOOD = """\
controllers:
  pos: {kind: pos, tolerance: 0.005}
  rot: {kind: rot, tolerance: 0.05}
causal_graphs:
  insert: {connect: true, controllers: [pos, rot], effects: ["connected(?obj, ?target)"]}
temporal_graphs:
  insert: {params: [obj, target], steps: [{move: ready}, compose, connect, gripper_open]}
"""


def test_good_yaml_loads():
    assert len(CausalControlBasis.from_yaml(GOOD).action_space("insert")) == 2


def test_yaml_syntax_error_names_the_line():
    text = GOOD.replace("tolerance: 0.05}", "tolerance: [0.05}")
    fails(r"basis YAML is not valid YAML at line 3", from_yaml, text)


def test_yaml_duplicate_key_names_the_line():
    text = GOOD.replace("  rot: {kind: rot", "  pos: {kind: rot")
    fails(r"basis YAML is not valid YAML at line 3, column 3: duplicate key 'pos'", from_yaml, text)


def test_yaml_wrong_type_names_the_place():
    text = GOOD.replace("tolerance: 0.005", "tolerance: 5e-3")
    msg = fails(
        r"basis YAML: controllers.pos.tolerance must be a number, got text '5e-3'", from_yaml, text
    )
    assert "write 5.0e-3" in msg


def test_yaml_wrong_container_type():
    text = GOOD.replace("controllers: [pos, rot]", "controllers: pos")
    fails(r"causal_graphs.insert.controllers must be a list", from_yaml, text)


def test_yaml_missing_key():
    text = GOOD.replace("{kind: pos, tolerance: 0.005}", "{kind: pos}")
    fails(r"controllers.pos is missing the key 'tolerance'", from_yaml, text)


def test_yaml_missing_controllers():
    fails(r"basis YAML is missing the key 'controllers'", from_yaml, "causal_graphs: {}\n")


def test_yaml_unknown_key():
    text = GOOD.replace("{kind: pos, tolerance: 0.005}", "{kind: pos, tolerence: 0.005}")
    fails(r"controllers.pos has unknown key 'tolerence'", from_yaml, text)


def test_yaml_unknown_top_level_key():
    fails(r"basis YAML has unknown key 'graphs'", from_yaml, GOOD + "graphs: {}\n")


def test_yaml_bad_step():
    text = GOOD.replace("{move: ready}", "{move: ready, via: pose}")
    fails(
        r"temporal_graphs.insert.steps\[0\] must be a step kind or a one-key mapping",
        from_yaml,
        text,
    )


def test_yaml_empty_and_not_a_mapping():
    fails(r"basis YAML is empty", from_yaml, "")
    fails(r"basis YAML must be a mapping, got a list", from_yaml, "- 1\n")


def test_yaml_missing_file(tmp_path):
    fails(r"basis file .*nope.yaml does not exist", from_yaml, tmp_path / "nope.yaml")


# ---- DOT ----------------------------------------------------------------------------------


def test_temporal_dot_has_the_steps_and_a_blue_compose_box():
    b = default_basis()
    dot = b.temporal_dot("insert")
    assert dot.startswith('digraph "temporal insert" {') and dot.rstrip().endswith("}")
    for label in ("move ready", "compose insert", "{pos, rot}", "connect", "gripper open"):
        assert label in dot
    box = next(line for line in dot.splitlines() if "compose insert" in line)
    assert "shape=box" in box and "fillcolor" in box and "#2f6fdf" in box
    assert dot.count("->") == 3
    chosen = b.temporal_dot("insert", Composition(("rot", "pos")))
    assert "pos ◁ rot" in chosen


def test_pick_up_dot_has_no_blue_box():
    dot = default_basis().temporal_dot("pick-up")
    for label in (
        "gripper open",
        "move pre grasp",
        "move grasp",
        "gripper close",
        "move post grasp",
    ):
        assert f'"{label}"' in dot
    assert "fillcolor" not in dot


def test_causal_dot_has_preconditions_controllers_and_effects():
    dot = default_basis().causal_dot("screw")
    for node in ("holding(?obj)", '"pos"', '"rot"', '"screw"', "connected(?obj, ?target)"):
        assert node in dot
    assert to_dot(default_basis().causal("phi-pos")).count("->") == 1


def test_to_dot_refuses_other_values():
    fails(r"to_dot draws causal or temporal graphs, not str", lambda: to_dot("insert"))


def test_yaml_aliases_are_refused_so_params_cannot_expand():
    """A "billion laughs" in a controller's params: 9 levels of 9 aliases, refused unread."""
    levels = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    levels += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 9)]
    text = "lol:\n" + "".join(f"  {line}\n" for line in levels)
    text += "controllers:\n  pos: {kind: pos, tolerance: 0.01, params: {gain: *a8}}\n"
    fails(
        r"basis YAML is not valid YAML at line 3, column \d+: aliases .* are not allowed",
        from_yaml,
        text,
    )
