"""Recovery chains: the escape controller, chains of compositions, and the recovery selector.

Walkouts here are kinematic (perfect tracking, no contact), whose stalls are joint limits and
local minima of the composed potential: what the escape is for, at a fraction of the cost.
"""

import numpy as np
import pytest

from ccb.composition import Chain, Composition, entry_of, parse_entry
from ccb.conditioned import ConditionedEstimator
from ccb.controllers import FrameGoal, GoalRequest, ReadyController
from ccb.diagrams.evaluate import RecoveryPolicy, records_from_results
from ccb.diagrams.scenario import Scenario
from ccb.diagrams.walkout import WalkoutConfig, WalkoutWorker
from ccb.errors import ControllerError
from ccb.estimates import PAIRED, RECOVERY, walkout_seed
from ccb.models.furniture import load_furniture
from ccb.stats import Outcome

SEED = 3


@pytest.fixture(scope="module")
def worker():
    spec = load_furniture("swivel_chair")
    config = WalkoutConfig.from_scenario(Scenario(), spec, "insert", fidelity="kinematic")
    return WalkoutWorker(config.validate())


# ---- the escape controller -------------------------------------------------------------


def _request(ik, q_start=(0.0, 0.0)):
    X = np.eye(4)
    X[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]  # the goal's z is the world's -y
    X[:3, 3] = [0.5, 0.2, 0.3]
    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    return GoalRequest(FrameGoal(X), np.array(q_start), lo, hi, ik=ik)


def test_the_ready_goal_is_ik_of_the_site_raised_along_its_own_z():
    seen = []

    def ik(X_WF, seed):
        seen.append((X_WF.copy(), seed.copy()))
        return np.array([0.3, 2.0])  # the second joint beyond its limit

    goal = ReadyController(distance=0.05).goal(_request(ik, (0.1, -0.2)))
    X, seed = seen[0]
    np.testing.assert_allclose(X[:3, 3], [0.5, 0.2 - 0.05, 0.3])  # 5 cm along the goal's z
    np.testing.assert_allclose(seed, [0.1, -0.2])  # seeded where the arm is
    np.testing.assert_allclose(goal, [0.3, 1.0])  # clipped to the limits


def test_a_ready_goal_needs_an_ik_that_finds_one():
    with pytest.raises(ControllerError, match="needs the arm's IK"):
        ReadyController().goal(_request(None))
    with pytest.raises(ControllerError, match="no IK solution"):
        ReadyController().goal(_request(lambda X, seed: None))
    with pytest.raises(ControllerError, match="ik is a function"):
        _request("not a function")


# ---- chains ----------------------------------------------------------------------------


def test_chain_labels_round_trip():
    chain = parse_entry("escape -> rot <| pos")
    assert isinstance(chain, Chain) and chain.label == "escape → rot ◁ pos"
    assert chain.stages == (Composition(("escape",)), Composition(("pos", "rot")))
    assert entry_of(chain.label, chain.priority) == chain
    assert parse_entry("rot ◁ pos") == Composition(("pos", "rot"))
    for bad in ([Composition(("pos",))], ["pos", "rot"], "pos"):
        with pytest.raises(ControllerError):
            Chain(bad)


def test_a_chain_runs_its_stages_in_turn_within_t_updates(worker):
    comp, chain = "rot ◁ pos", "escape → rot ◁ pos"
    for i in range(4):
        a = worker.run(comp, i, SEED, paired=True)
        b = worker.run(chain, i, SEED, paired=True)
        assert a.seed == b.seed == walkout_seed(SEED, PAIRED, i)
        assert a.q_start == b.q_start and a.q_goal == b.q_goal  # paired: one (s, s')
        assert b.stages == ("escape", comp) and a.stages is None
        assert b.updates <= worker.config.steps
    short = WalkoutWorker(
        WalkoutConfig.from_scenario(
            Scenario(), worker.config.furniture, "insert", fidelity="kinematic", steps=6
        ).validate()
    )
    r = short.run("rot ◁ pos → escape → rot ◁ pos", 0, SEED, paired=True)
    assert r.updates <= 6 and r.outcome is Outcome.PARTIAL  # the budget ran out
    with pytest.raises(ControllerError, match="does not allow"):
        worker.stages_of(parse_entry("escape ◁ pos"))  # the escape runs alone


def test_an_escape_no_ik_reaches_is_skipped(worker, monkeypatch):
    """The chain goes on to the connect from where it is (the IK's failure is the input)."""
    plain = worker.run("rot ◁ pos", 1, SEED, paired=True)
    monkeypatch.setattr(worker.kinematics, "solve_ik", lambda *a, **k: None)
    r = worker.run("escape → rot ◁ pos", 1, SEED, paired=True)
    assert r.stages == ("escape", "rot ◁ pos")
    assert (r.outcome, r.updates, r.phi_end) == (plain.outcome, plain.updates, plain.phi_end)


# ---- the recovery selector -------------------------------------------------------------


def test_recovery_escapes_a_stall_and_never_repeats_what_failed(worker):
    comps = ("rot ◁ pos", "pos ◁ rot")
    chains = ("escape → rot ◁ pos", "escape → pos ◁ rot")
    train = [worker.run(e, i, 11) for e in comps + chains for i in range(40)]
    kin = worker.kinematics
    records = records_from_results(train, kin.q_lo, kin.q_hi, {"action": "insert", "seed": 11})
    policy = RecoveryPolicy(ConditionedEstimator().fit(records), comps, comps + chains, 2, "x")
    stalled = 0
    for i in range(12):
        r = worker.run_recovery(i, SEED, policy)
        assert r.composition_label == RECOVERY and r.updates <= worker.config.steps
        first = worker.run(r.stages[0], i, SEED, paired=True)
        assert first.q_start == r.q_start  # the recovery starts from pair i too
        if first.outcome is Outcome.MET:
            assert r.stages == (r.stages[0],) and r.outcome is Outcome.MET
            continue
        stalled += 1  # a local minimum or a joint limit: the selector switches
        assert len(r.stages) > 1
        connects = [s for s in r.stages if s != "escape"]
        assert connects[1] != connects[0] or r.stages[1] == "escape"  # not the same again
        assert r.outcome is Outcome.MET
    assert stalled >= 1  # these pairs hold stalls to recover from
