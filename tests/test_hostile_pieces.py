"""A hostile tester's pieces, bases, scenarios and API calls for the furniture-from-data
release: each bad input must meet one sentence (CLI: exit 2) or a typed CcbError, never a
traceback, a silently wrong station or a lost file.

The tests that fail on the code they were written against show a defect each; the others
hold behaviours that were found right and must stay so.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from clitools import ccb, refused
from pieces import one_legged

from ccb.basis import CausalControlBasis
from ccb.errors import CcbError, ControllerError, ModelError, ScenarioError
from ccb.models.furniture import load_furniture

SHIPPED_BASIS = (Path(__file__).parents[1] / "ccb" / "data" / "furniture_basis.yaml").read_text()
PICK_UP = (
    "steps: [gripper_open, {move: pre_grasp}, {move: grasp}, gripper_close, {move: post_grasp}]"
)
SCREW = """  screw:
    params: [obj, target]
    steps: [{move: ready}, compose, connect, gripper_open]"""


def piece(directory: Path, yaml_edit=None, sdf_edit=None) -> Path:
    """The one-legged `bench` in `directory`, its YAML and SDF text passed through the edits."""
    one_legged(directory)
    for name, edit in (("bench.yaml", yaml_edit), ("bench.sdf", sdf_edit)):
        if edit is not None:
            path = directory / name
            path.write_text(edit(path.read_text()))
    return directory


def station_of(directory: Path):
    """The station of the bench in `directory` (loads the piece, places it, builds the plant)."""
    from ccb.diagrams.scenario import load_scenario
    from ccb.diagrams.station import build_station

    return build_station(load_scenario(furniture="bench", furniture_path=[str(directory)]))


def _leg_model(sdf: str) -> str:
    return sdf.replace(
        '<frame name="leg0-top',
        '<link name="extra"><pose>0 0 0.5 0 0 0</pose></link><frame name="leg0-top',
        1,
    )


# ---- 1. pieces whose SDF only Drake refuses: the station must refuse them in one sentence --

DRAKE_ONLY = {
    "two links in one part": _leg_model,
    "a relative mesh URI that does not exist": lambda s: s.replace(
        "</link>",
        '<visual name="m"><geometry><mesh><uri>meshes/none.obj</uri></mesh></geometry>'
        "</visual></link>",
        1,
    ),
    "a pose that is no pose": lambda s: s.replace(
        "<pose>0 0.205 0 0 0 0</pose>", "<pose>zero</pose>"
    ),
    "a frame attached to nothing": lambda s: s.replace(
        '<frame name="grasp" attached_to="leg0">', '<frame name="grasp" attached_to="nowhere">'
    ),
    "a root that is not <sdf>": lambda s: s.replace("<sdf ", "<foo ", 1).replace(
        "</sdf>", "</foo>"
    ),
    "two top-level models": lambda s: s.replace(
        "</sdf>", '<model name="other"><link name="o"/></model></sdf>'
    ),
    "a part model nested in a part": lambda s: s.replace(
        '<frame name="grasp"', '<model name="top"><link name="top"/></model><frame name="grasp"', 1
    ),
}


@pytest.mark.parametrize("edit", DRAKE_ONLY.values(), ids=DRAKE_ONLY)
def test_an_sdf_that_only_drake_refuses_is_a_ccb_error(tmp_path, edit):
    """`ccb plan` passes these; the station died with Drake's RuntimeError or a ValueError."""
    d = piece(tmp_path, sdf_edit=edit)
    with pytest.raises(CcbError):
        load_furniture("bench", [d])
        station_of(d)


def test_the_cli_station_of_a_two_linked_part_is_one_sentence(tmp_path):
    d = piece(tmp_path / "p", sdf_edit=_leg_model)
    out = ccb("station", "--furniture", "bench", "--furniture-path", str(d), "--duration", "0.01")
    refused(out, "leg0")  # was: a traceback ending in "ValueError: too many values to unpack"


def test_an_sdf_model_the_yaml_does_not_list_is_not_loaded_silently(tmp_path):
    ghost = (
        '<model name="ghost"><pose>0 0 1.0 0 0 0</pose><link name="ghost"><collision name="c">'
        "<geometry><box><size>0.1 0.1 0.1</size></box></geometry></collision></link></model>"
    )
    d = piece(
        tmp_path, sdf_edit=lambda s: s.replace("</model>\n</sdf>", ghost + "</model>\n</sdf>")
    )
    try:
        station = station_of(d)
    except CcbError:
        return  # refused: fine
    # was: a free box 'bench::ghost' in the plant, not placed, not reported
    assert not station.plant.HasModelInstanceNamed("bench::ghost")


# ---- 2. the YAML: values and keys the loader must refuse -----------------------------------

PART_VALUES = {
    "NaN footprint": ("footprint_radius: 0.035", "footprint_radius: .nan", "footprint_radius"),
    "infinite footprint": ("footprint_radius: 0.035", "footprint_radius: .inf", "footprint_radius"),
    "boolean footprint": ("footprint_radius: 0.035", "footprint_radius: true", "footprint_radius"),
    "NaN rest height": (
        "footprint_radius: 0.035, rest_height: 0.0",
        "footprint_radius: 0.035, rest_height: .nan",
        "rest_height",
    ),
    "rest height 5 m below": (
        "footprint_radius: 0.035, rest_height: 0.0",
        "footprint_radius: 0.035, rest_height: -5.0",
        "rest_height",
    ),
    "misspelt key": (
        "footprint_radius: 0.035, rest_height: 0.0",
        "footprint_radius: 0.035, rest_hieght: 0.05",
        "rest_hieght",
    ),
    "unknown connection key": ("action: screw,", "action: screw, angle: 90,", "angle"),
}


@pytest.mark.parametrize(("old", "new", "field"), PART_VALUES.values(), ids=PART_VALUES)
def test_a_bad_part_value_is_a_model_error_naming_the_field(tmp_path, old, new, field):
    """Loaded before: NaN/inf/true footprints met a misleading placement error ("lower the
    clearance") or none, a NaN rest height a RuntimeError from SceneGraph, -5 m and the
    misspelt 'rest_hieght' a station built silently wrong."""
    d = piece(tmp_path, yaml_edit=lambda t: t.replace(old, new))
    with pytest.raises(ModelError, match=field):
        load_furniture("bench", [d])


def test_a_piece_without_parts_is_refused_in_one_sentence(tmp_path):
    d = piece(tmp_path, yaml_edit=lambda t: "name: bench\nparts: []\n")
    with pytest.raises(CcbError):  # was: ValueError "max() arg is an empty sequence"
        load_furniture("bench", [d])
        station_of(d)


def test_overlapping_interchangeable_groups_are_refused(tmp_path):
    """Accepted before; the 'nearest the jig first' labelling then failed in 12 of 40 seeds."""
    shipped = Path(load_furniture("stool").source)
    (tmp_path / "stoolx.sdf").write_text(
        shipped.with_suffix(".sdf")
        .read_text()
        .replace('<model name="stool">', '<model name="stoolx">')
    )
    text = shipped.read_text().replace("name: stool", "name: stoolx")
    (tmp_path / "stoolx.yaml").write_text(
        text.replace("[leg0, leg1, leg2]", "[leg0, leg1]\n  - [leg1, leg2]")
    )
    with pytest.raises(ModelError, match="interchangeable"):
        load_furniture("stoolx", [tmp_path])


# ---- 3. files that are not what they say --------------------------------------------------


@pytest.mark.parametrize("kind", ["dangling", "loop"])
def test_a_broken_symlink_as_the_yaml_is_a_model_error(tmp_path, kind):
    d = piece(tmp_path)
    (d / "bench.yaml").unlink()
    (d / "bench.yaml").symlink_to(d / ("nowhere.yaml" if kind == "dangling" else "bench.yaml"))
    with pytest.raises(ModelError):  # was: a bare FileNotFoundError / OSError ELOOP
        load_furniture("bench", [d])


def test_a_directory_named_like_the_sdf_is_named_in_the_error(tmp_path):
    d = piece(tmp_path)
    (d / "bench.sdf").unlink()
    (d / "bench.sdf").mkdir()
    with pytest.raises(ModelError, match="bench.sdf"):  # was: "unknown furniture 'bench'"
        load_furniture("bench", [d])


def test_a_fifo_as_the_yaml_is_refused_without_waiting(tmp_path):
    d = piece(tmp_path)
    (d / "bench.yaml").unlink()
    os.mkfifo(d / "bench.yaml")
    with pytest.raises(ModelError, match="not a regular file"):
        load_furniture("bench", [d])


@pytest.mark.parametrize(
    "head",
    [
        '<!DOCTYPE sdf [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">'
        '<!ENTITY c "&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;"><!ENTITY d "&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;">'
        '<!ENTITY e "&d;&d;&d;&d;&d;&d;&d;&d;&d;&d;"><!ENTITY f "&e;&e;&e;&e;&e;&e;&e;&e;&e;&e;">'
        '<!ENTITY g "&f;&f;&f;&f;&f;&f;&f;&f;&f;&f;">]>',
        '<!DOCTYPE sdf [<!ENTITY g SYSTEM "file:///etc/hostname">]>',
    ],
    ids=["billion laughs", "external entity"],
)
def test_xml_entity_tricks_are_model_errors(tmp_path, head):
    d = piece(tmp_path, sdf_edit=lambda s: head + s.replace("</sdf>", "<x>&g;</x></sdf>"))
    with pytest.raises(ModelError, match="cannot read the furniture model"):
        load_furniture("bench", [d])


def test_a_mesh_beside_a_piece_in_a_directory_with_odd_characters_loads(tmp_path):
    from pydrake.multibody.plant import MultibodyPlant

    from ccb.models.furniture import add_furniture, make_parser

    d = tmp_path / "my pieces %41 #x"
    knob = (
        '<visual name="k"><geometry><mesh><uri>meshes/k.obj</uri></mesh></geometry></visual></link>'
    )
    piece(d, sdf_edit=lambda s: s.replace("</link>", knob, 1))
    (d / "meshes").mkdir()
    (d / "meshes" / "k.obj").write_text("v 0 0 0\nv 0.01 0 0\nv 0 0.01 0\nf 1 2 3\n")
    plant = MultibodyPlant(0.0)
    add_furniture(plant, make_parser(plant), load_furniture("bench", [d]))


# ---- 4. search paths, CLI and API ---------------------------------------------------------


def test_the_cli_refuses_bad_furniture_paths_and_shadowing(tmp_path):
    d = piece(tmp_path / "p")
    refused(ccb("plan", "bench", "--furniture-path", ""), "empty")
    refused(ccb("plan", "bench", "--furniture-path", str(d / "bench.yaml")), "is not a directory")
    one_legged(tmp_path / "q", "table")
    refused(ccb("plan", "table", "--furniture-path", str(tmp_path / "q")), "in both", "rename one")


def test_load_furniture_with_no_path_is_a_model_error():
    with pytest.raises(ModelError):  # was: TypeError 'NoneType' object is not iterable
        load_furniture("table", None)


def test_the_domain_is_never_written_over_the_pieces_own_files(tmp_path):
    d = piece(tmp_path / "p")
    before = (d / "bench.yaml").read_text()
    out = ccb("plan", "bench", "--furniture-path", str(d), "--domain-out", str(d / "bench.yaml"))
    assert (d / "bench.yaml").read_text() == before, "the piece's YAML now holds PDDL"
    refused(out, "bench.yaml")


def test_a_station_report_is_never_written_over_the_pieces_sdf(tmp_path):
    d = piece(tmp_path / "p")
    before = (d / "bench.sdf").read_text()
    out = ccb(
        "station", "--furniture", "bench", "--furniture-path", str(d), "--duration", "0.01",
        "--json", str(d / "bench.sdf"),
    )  # fmt: skip
    assert (d / "bench.sdf").read_text() == before, "the piece's SDF now holds JSON"
    refused(out, "bench.sdf")


def test_the_domain_out_refusals_that_hold(tmp_path):
    d = piece(tmp_path / "p")
    basis = tmp_path / "b.yaml"
    basis.write_text(SHIPPED_BASIS)
    args = ("plan", "bench", "--furniture-path", str(d))
    refused(ccb(*args, "--basis", str(basis), "--domain-out", str(basis)), "one file")
    refused(ccb(*args, "--domain-out", str(tmp_path)), "is a directory")
    refused(ccb(*args, "--domain-out", "/dev/full"), "No space left")


def _fake_trial(scenario, *args, **kwargs):
    """A trial row as run_trial returns it, without the simulation."""
    return {
        "seed": scenario.seed, "plan": [], "method": "estimates", "connects": [],
        "success": True, "failure": None, "planning_s": 0.0, "selection_s": 0.0,
        "execution_s": 0.0, "sim_s": 0.0, "events": [], "faults": [],
    }  # fmt: skip


def test_run_trials_with_a_path_object_or_a_string_path(tmp_path, monkeypatch):
    from ccb.diagrams import assembly
    from ccb.diagrams.trials import run_trials

    monkeypatch.setattr(assembly, "run_trial", _fake_trial)
    d = piece(tmp_path / "p")
    with pytest.raises(ModelError, match="list"):  # was: "the furniture directory 't' ..."
        run_trials("bench", 1, 0, furniture_path=str(d), progress=False)
    with pytest.raises(ModelError):  # was: TypeError 'PosixPath' object is not iterable
        run_trials("bench", 1, 0, furniture_path=d, progress=False)


def test_run_trials_with_a_scenario_object_is_no_type_error(tmp_path, monkeypatch):
    from ccb.diagrams import assembly
    from ccb.diagrams.scenario import Scenario
    from ccb.diagrams.trials import run_trials

    monkeypatch.setattr(assembly, "run_trial", _fake_trial)
    d = piece(tmp_path / "p")
    try:  # accepted, or refused in one sentence; was: TypeError "expected str, bytes or ..."
        run_trials("bench", 1, 0, furniture_path=[d], scenario=Scenario(), progress=False)
    except CcbError:
        pass


def test_assemble_finds_the_piece_on_the_scenarios_furniture_path(tmp_path, monkeypatch):
    """`ccb station --scenario S` finds it; `ccb assemble bench --scenario S` said unknown."""
    from ccb.diagrams import assembly
    from ccb.diagrams.trials import run_trials

    monkeypatch.setattr(assembly, "run_trial", _fake_trial)
    d = piece(tmp_path / "p")
    scenario = tmp_path / "s.yaml"
    scenario.write_text(f"furniture_path: [{d}]\n")
    report = run_trials("bench", 1, 0, scenario=scenario, progress=False)
    assert report["furniture"] == "bench"


def test_estimate_options_refused_well(tmp_path):
    from ccb.diagrams.runner import estimate
    from ccb.errors import EstimatesError

    d = piece(tmp_path / "p")
    with pytest.raises(EstimatesError, match="walkouts"):
        estimate(None, "screw", walkouts=3)
    with pytest.raises(ModelError, match="list of directories"):
        estimate(None, "screw", furniture="bench", furniture_path=str(d), n=1, steps=3)
    with pytest.raises(EstimatesError, match="CausalControlBasis"):
        estimate(str(tmp_path / "b.yaml"), "screw", n=1, steps=3)


# ---- 5. bases the planner accepts and the supervisor cannot run ---------------------------


def _screw_table(basis, d, path):
    from ccb.diagrams.runner import estimate

    table = estimate(
        basis, "screw", n=1, steps=3, fidelity="kinematic", workers=1, furniture="bench",
        furniture_path=[str(d)], progress=False,
    )  # fmt: skip
    table.save(path)
    return path


def test_the_cli_assembly_with_a_basis_moving_to_an_unknown_target_is_one_sentence(tmp_path):
    d = piece(tmp_path / "p")
    text = SHIPPED_BASIS.replace(
        "{move: pre_grasp}, {move: grasp}", "{move: hover}, {move: pre_grasp}, {move: grasp}"
    )
    basis = tmp_path / "hover.yaml"
    basis.write_text(text)
    table = _screw_table(CausalControlBasis.from_yaml(text), d, tmp_path / "t.json")
    plan = ccb("plan", "bench", "--furniture-path", str(d), "--basis", str(basis))
    assert plan.returncode == 0, plan.stderr
    out = ccb(
        "assemble", "bench", "--furniture-path", str(d), "--basis", str(basis), "--estimates",
        str(table), "--quiet", "--json", str(tmp_path / "a.json"),
    )  # fmt: skip
    refused(out, "hover")  # was: a traceback ending in "ValueError: unknown move target 'hover'"


UNRUNNABLE = {
    "a sub-action step": SHIPPED_BASIS.replace(
        SCREW, SCREW.replace("[{move: ready},", "[{action: pick-up}, {move: ready},")
    ),
    "a controller step": SHIPPED_BASIS.replace(
        PICK_UP, PICK_UP.replace("[gripper_open,", "[{controller: pos}, gripper_open,")
    ),
    "a move to ready in the pick-up": SHIPPED_BASIS.replace(
        PICK_UP, PICK_UP.replace("[gripper_open,", "[{move: ready}, gripper_open,")
    ),
}


@pytest.mark.parametrize("text", UNRUNNABLE.values(), ids=UNRUNNABLE)
def test_a_basis_step_the_supervisor_cannot_run_is_a_ccb_error(tmp_path, text):
    """domain_pddl plans these (its docstring promises sub-actions and controller steps);
    the supervisor raised ValueError ("cannot run a 'action' step", "not enough values to
    unpack") from inside the simulation."""
    from ccb.diagrams.trials import run_trials

    assert text != SHIPPED_BASIS
    d = piece(tmp_path / "p")
    basis = CausalControlBasis.from_yaml(text)
    table = _screw_table(basis, d, tmp_path / "t.json")
    with pytest.raises(CcbError):
        run_trials(
            "bench", 1, 0, furniture_path=[d], basis=basis, estimates_paths=[table],
            progress=False, max_sim_s=20.0,
        )  # fmt: skip


def test_a_basis_with_a_predicate_pddl_cannot_hold_is_one_sentence(tmp_path):
    text = SHIPPED_BASIS.replace(
        '"aligned(?obj, ?target)", "connected', '"größe(?obj)", "connected', 1
    )
    basis = tmp_path / "b.yaml"
    basis.write_text(text)
    refused(ccb("plan", "table", "--basis", str(basis)), "größe", "PDDL")


# ---- 6. the scenario tree ----------------------------------------------------------------


def test_nested_scenario_keys_and_types_are_refused(tmp_path):
    from ccb.diagrams.scenario import load_scenario

    for text, word in [
        ("composer: {perido: 0.1}\n", "perido"),
        ("supervisor: {armm: left}\n", "armm"),
        ("composer: {period: fast}\n", "fast"),
        ("composer: {period: 0.001}\n", "time step"),
        ("supervisor: {retry: maybe}\n", "maybe"),
        ("supervisor: {in_hand: .nan}\n", "in_hand"),
    ]:
        with pytest.raises(ScenarioError, match=word):
            load_scenario(data=text)


def test_a_bare_string_furniture_path_in_a_scenario_is_named_as_such():
    from ccb.diagrams.scenario import load_scenario

    with pytest.raises(
        ScenarioError, match="furniture_path"
    ):  # was: "directory 't' (--furniture-path)"
        load_scenario(data="furniture_path: /tmp\n")


def test_a_plant_step_of_ten_seconds_is_refused():
    """Accepted (period 1000 s): `ccb station` then took no plant step and reported '2.0 s
    simulated ... 1304 µs per plant step'."""
    from ccb.diagrams.scenario import load_scenario

    with pytest.raises(ScenarioError):
        load_scenario(data="composer: {period: 1000.0}\nplant_config: {time_step: 10.0}\n")


def test_the_left_arm_either_assembles_or_is_refused(tmp_path):
    """`supervisor: {arm: left}` was accepted, and every trial failed: the placement was the
    right gripper's reach, so the left arm found no IK solution for any pre-grasp. The arm is
    now the scenario's `arm`, and the placement that arm's workspace."""
    d = piece(tmp_path / "p")
    scenario = tmp_path / "left.yaml"
    scenario.write_text("arm: left\n")
    out = ccb(
        "assemble", "bench", "--furniture-path", str(d), "--scenario", str(scenario), "--quiet",
        "--json", str(tmp_path / "a.json"),
    )  # fmt: skip
    if out.returncode == 2:
        refused(out, "left")
        return
    assert out.returncode == 0, out.stderr
    assert "FAILED" not in out.stdout, out.stdout


def test_online_selection_walks_out_with_the_scenarios_composer(tmp_path, monkeypatch):
    """The execution's compositions run by `scenario.composer`; the online selector's
    walkouts ran with the default ComposerSettings whatever the scenario said."""
    from ccb.diagrams import walkout
    from ccb.diagrams.trials import run_trials

    seen = []

    class Captured(Exception):
        pass

    def capture(config, basis=None):
        seen.append(config)
        raise Captured

    monkeypatch.setattr(walkout, "WalkoutWorker", capture)
    d = piece(tmp_path / "p")
    scenario = tmp_path / "s.yaml"
    scenario.write_text("composer: {formula: projection, period: 0.1, window: 7}\n")
    with pytest.raises(Captured):
        run_trials(
            "bench", 1, 0, furniture_path=[d], method="online", scenario=scenario,
            progress=False,
        )  # fmt: skip
    settings = seen[0].settings
    assert (settings.formula, settings.period, settings.window) == ("projection", 0.1, 7)


# ---- 7. goals and compositions from Python -------------------------------------------------


def _controllers():
    from ccb.basis import default_basis
    from ccb.controllers import controllers_from_basis
    from ccb.systems.supervisor import move_controllers

    return {
        **controllers_from_basis(default_basis(), ["pos", "rot", "screw"]),
        **move_controllers(default_basis(), ["joint"]),
    }


def _site():
    from ccb.controllers import FrameGoal

    return FrameGoal(np.eye(4), ())


@pytest.mark.parametrize(
    "q", [[0.0], 0.0, np.zeros((7, 7)), None], ids=["one joint", "scalar", "matrix", "none"]
)
def test_a_goal_request_of_the_wrong_shape_is_a_controller_error(q):
    from ccb.controllers import GoalRequest, goals_for

    with pytest.raises(ControllerError):  # was: IndexError / TypeError
        goals_for(_controllers(), GoalRequest(_site(), q, q, q))


def test_a_goal_request_with_a_nan_goal_is_a_controller_error():
    """A NaN q_start is refused (screw), but a NaN q_goal became NaN joint and screw goals."""
    from ccb.controllers import GoalRequest, goals_for

    q, lo, hi = np.zeros(7), -np.ones(7), np.ones(7)
    with pytest.raises(ControllerError):
        goals_for(_controllers(), GoalRequest(_site(), q * np.nan, lo, hi))  # holds
    with pytest.raises(ControllerError):
        goals_for(_controllers(), GoalRequest(_site(), q, lo, hi, q_goal=q * np.nan))


def test_goals_for_takes_a_mapping_of_controllers():
    from ccb.controllers import GoalRequest, goals_for

    q = np.zeros(7)
    with pytest.raises(ControllerError):  # was: AttributeError 'list' object has no 'items'
        goals_for(list(_controllers().values()), GoalRequest(_site(), q, q - 1, q + 1))


def _builder():
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    builder = DiagramBuilder()
    return builder, builder.AddSystem(ConstantVectorSource(np.zeros(14))).get_output_port()


def test_add_composition_takes_a_label_and_refuses_a_bad_one():
    from ccb.systems.composition import add_composition
    from ccb.systems.kinematics import ArmKinematics

    builder, port = _builder()  # was: AttributeError 'str' object has no 'priority'
    added = add_composition(
        builder, "pos <| rot", _controllers(), ArmKinematics("baxter", "right"), port
    )
    assert list(added.goal_inputs) == ["rot", "pos"]
    with pytest.raises(ControllerError):
        add_composition(
            builder, "pos <| <|", _controllers(), ArmKinematics("baxter", "right"), port
        )


def test_one_composition_twice_with_two_suffixes_builds():
    """The suffix names the controllers but not the composer: Build() raised SystemExit."""
    from ccb.composition import Composition
    from ccb.systems.composition import add_composition
    from ccb.systems.kinematics import ArmKinematics

    builder, port = _builder()
    for suffix in ("_a", "_b"):
        add_composition(
            builder, Composition.parse("pos <| rot"), _controllers(),
            ArmKinematics("baxter", "right"), port, suffix=suffix,
        )  # fmt: skip
    builder.Build()
