"""Dynamic and kinematic walkouts are two real code paths that must agree on insert."""

from ccb.basis import default_basis
from ccb.diagrams.runner import estimate


def test_dynamic_and_kinematic_insert_estimates_agree_within_their_intervals():
    tables = {
        fidelity: estimate(
            default_basis(), "insert", fidelity=fidelity, n=24, seed=5, workers=1, progress=False
        )
        for fidelity in ("dynamic", "kinematic")
    }
    dynamic = {e.label: e for e in tables["dynamic"].estimates}
    kinematic = {e.label: e for e in tables["kinematic"].estimates}
    assert set(dynamic) == set(kinematic) == {"pos ◁ rot", "rot ◁ pos"}
    for label, d in dynamic.items():
        k = kinematic[label]
        print(f"{label}: dynamic {d.p_hat:.3f} {d.ci95}, kinematic {k.p_hat:.3f} {k.ci95}")
        assert d.ci95[0] <= k.p_hat <= d.ci95[1] and k.ci95[0] <= d.p_hat <= k.ci95[1]
