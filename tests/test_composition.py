"""Composition: the paper's notation, priority lists, parsing errors, the action space."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ccb.composition import Composition, all_compositions, permutations_of
from ccb.errors import CcbError, ControllerError

names = st.lists(st.sampled_from(["pos", "rot", "screw", "pose", "grip"]), min_size=1, max_size=4)


def test_label_is_lowest_priority_first():
    c = Composition(("rot", "pos"))
    assert c.priority == ("rot", "pos")
    assert c.label == "pos ◁ rot" == str(c)
    assert list(c) == ["rot", "pos"]
    assert len(c) == 2
    assert c.controllers == frozenset({"pos", "rot"})


def test_chain_reads_subject_to():
    c = Composition.parse("screw ◁ pos ◁ rot")
    assert c.priority == ("rot", "pos", "screw")  # rot highest, then pos, then screw


@pytest.mark.parametrize(
    "text", ["pos ◁ rot", "pos<|rot", "  pos   <|  rot ", "pos◁rot", ["rot", "pos"], ("rot", "pos")]
)
def test_parse_forms_agree(text):
    assert Composition.parse(text) == Composition(("rot", "pos"))


def test_parse_single_and_mixed_separators():
    assert Composition.parse("pos").priority == ("pos",)
    assert Composition.parse("screw <| pos ◁ rot").label == "screw ◁ pos ◁ rot"
    c = Composition(("rot", "pos"))
    assert Composition.parse(c) is c


def test_value_semantics():
    a, b = Composition.parse("pos ◁ rot"), Composition(("rot", "pos"))
    assert a == b and hash(a) == hash(b)
    assert a != Composition(("pos", "rot"))
    assert len({a, b, Composition(("pos", "rot"))}) == 2
    with pytest.raises(AttributeError):
        a.priority = ("x",)  # frozen


@settings(deadline=None, derandomize=True, max_examples=100)
@given(names.map(lambda xs: tuple(dict.fromkeys(xs))))
def test_label_round_trips(priority):
    c = Composition(priority)
    assert Composition.parse(c.label) == c
    assert Composition.parse(c.label.replace("◁", "<|")) == c
    assert Composition.parse(list(priority)) == c


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("", "empty"),
        ("   ", "empty"),
        ([], "empty"),
        ("pos ◁ ", "empty controller name"),
        ("◁ pos", "empty controller name"),
        ("pos ◁ pos", "repeats controller 'pos'"),
        (["rot", "pos", "rot"], "repeats controller 'rot'"),
        ("a ◁ b ◁ c ◁ d ◁ e", "at most 4"),
        ("pos, rot", "not a valid controller name"),
        ("pos < rot", "not a valid controller name"),
        ("1pos", "not a valid controller name"),
        (["pos", 3], "must be strings"),
        (42, "label or a list"),
    ],
)
def test_parse_errors_name_the_problem(text, words):
    with pytest.raises(ControllerError, match=words) as info:
        Composition.parse(text)
    assert isinstance(info.value, CcbError)
    assert str(info.value).endswith(".")


def test_constructor_rejects_a_bare_string():
    with pytest.raises(ControllerError, match="parse"):
        Composition("pos")


def test_validate_for_names_unknown_controllers():
    c = Composition.parse("screw ◁ pos ◁ rot")
    assert c.validate_for({"pos", "rot", "screw"}) is c
    with pytest.raises(ControllerError, match="uses 'screw', which"):
        c.validate_for({"pos", "rot"})


def test_permutations_counts_and_order():
    two = permutations_of(["pos", "rot"])
    assert [c.label for c in two] == ["rot ◁ pos", "pos ◁ rot"]
    three = permutations_of(["pos", "rot", "screw"])
    assert len(three) == 6 == len(set(three))
    assert {c.controllers for c in three} == {frozenset({"pos", "rot", "screw"})}
    assert permutations_of({"rot", "pos"}) == two  # sets are sorted first
    with pytest.raises(ControllerError, match="repeats"):
        permutations_of(["pos", "pos"])


def test_action_space_is_permutations_of_every_subset():
    space = all_compositions(["pos", "rot", "screw"])
    assert len(space) == 3 + 6 + 6 == len(set(space))
    assert [len(c) for c in space] == [1] * 3 + [2] * 6 + [3] * 6
    assert space == all_compositions(["pos", "rot", "screw"])  # deterministic
    assert len(all_compositions(["pos", "rot", "screw"], sizes=[2])) == 6
    assert len(all_compositions(["pose", "pos", "rot", "screw"])) == 4 + 12 + 24 + 24
    assert max(len(c) for c in all_compositions(list("abcdef"))) == 4  # capped at 4
    with pytest.raises(ControllerError, match="size 4"):
        all_compositions(["pos", "rot", "screw"], sizes=[4])
    with pytest.raises(ControllerError, match="at least one"):
        all_compositions([])
