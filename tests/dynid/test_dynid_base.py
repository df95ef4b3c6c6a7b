"""Base parameters (Gautier's numerical QR): counts, exact reparametrisation, report."""

import numpy as np
import pytest

import dynid

# (inertial only, + armature, + friction and offset, all); see the test docstring for why
COUNTS = {
    "staubli_tx90.urdf": (36, 40, 54, 58),
    "panda_gaz_nohand.urdf": (43, 48, 64, 69),
}


def _pinocchio_counts(urdf_path) -> tuple[int, int, int, int]:
    """The four counts as ranks of Pinocchio's joint-torque regressor (an independent
    implementation) over 60 random states, with the joint columns appended: armature
    ``qdd_j``, viscous ``qd_j``, Coulomb ``sign(qd_j)`` and offset ``1`` on joint ``j``'s row."""
    pin = pytest.importorskip("pinocchio")
    model = pin.buildModelFromUrdf(str(urdf_path))
    data, n, rng = model.createData(), model.nv, np.random.default_rng(0)
    rows = []
    for _ in range(60):
        q, (qd, qdd) = pin.randomConfiguration(model), rng.normal(size=(2, n))
        Y = pin.computeJointTorqueRegressor(model, data, q, qd, qdd)
        rows.append(np.hstack([Y, np.diag(qdd), np.diag(qd), np.diag(np.sign(qd)), np.eye(n)]))
    A, P = np.vstack(rows), 10 * n

    def rank(cols):
        s = np.linalg.svd(A[:, cols], compute_uv=False)
        return int(np.sum(s > 1e-10 * s[0]))

    inertial, arm, fric = list(range(P)), list(range(P, P + n)), list(range(P + n, P + 4 * n))
    return rank(inertial), rank(inertial + arm), rank(inertial + fric), rank(inertial + arm + fric)


@pytest.fixture(scope="module", params=["ur5_robot.urdf", "panda()", "tx90()"])
def robot(request):
    """Robots that need no recorded data: the UR5 URDF of example-robot-data read as it is (its
    counts from Pinocchio's regressor), the Panda of ``dynid.models.panda()`` and the shipped
    TX90, which has the TX90 URDF's counts."""
    if request.param == "tx90()":
        return COUNTS["staubli_tx90.urdf"], dynid.models.tx90()
    if request.param == "panda()":
        return COUNTS["panda_gaz_nohand.urdf"], request.getfixturevalue("panda_robot")
    path = request.getfixturevalue("ur5_urdf_path")
    return _pinocchio_counts(path), dynid.robot_from_urdf(path)


def test_counts(robot):
    """36 (TX90) and 43 (Panda, Gaz et al. 2019) base inertial parameters; the UR5's from
    Pinocchio's regressor (:func:`_pinocchio_counts`). Armature: joint 1's
    rotor regroups with link 1's inertia about the vertical axis and joint 2's with link 2's
    about its own axis (perpendicular to joint 1), so n - 2 new ones; viscous, Coulomb and
    offset are independent for every joint (3 n: 18 and 21, the Panda's 21 of the data README)."""
    (inertial, arm, fric, every), r = robot
    assert dynid.base_parameters(r).count == inertial
    assert dynid.base_parameters(r, include=("inertial", "armature")).count == arm
    assert dynid.base_parameters(r, include=("inertial", "friction", "offset")).count == fric
    assert dynid.base_parameters(r, include="all").count == every


def test_base_regressor_reproduces_full_regressor(robot):
    _, r = robot
    n = r.n_joints
    rng = np.random.default_rng(7)
    # random physical-looking joint terms so that every column matters
    p = np.concatenate([np.asarray(r.inertial).ravel(), rng.uniform(0.1, 1, 4 * n)])
    r2 = r.with_parameters(p)
    bp = dynid.base_parameters(r2, include="all", seed=3)
    q, qd, qdd = rng.normal(size=(3, 8, n))
    W = np.asarray(r2.regressor(q, qd, qdd))
    Wb = np.asarray(bp.regressor(q, qd, qdd))
    assert Wb.shape == (8, n, bp.count)
    np.testing.assert_allclose(Wb @ np.asarray(bp.values), W @ p, atol=1e-9)
    np.testing.assert_allclose(Wb @ (np.asarray(bp.projection) @ p), W @ p, atol=1e-9)
    # the base set does not depend on the random samples
    assert dynid.base_parameters(r2, include="all", seed=11).names == bp.names


def test_report_names_unidentifiable_and_groups():
    r = dynid.models.tx90()  # the TX90 URDF's links and inertials (test_counts checks they agree)
    bp = dynid.base_parameters(r)
    text = bp.report()
    assert "36 of 84" in text
    # link 1 turns about the vertical z axis only: its mass and first moments never act
    for name in ("link_1.m", "link_1.m_cx", "link_1.I_xx"):
        assert name in bp.unidentifiable and name in text
    # the classic regrouping: link 1's I_zz absorbs what the distal links add about axis 1
    (g,) = [g for g in bp.groups if g.startswith("link_1.I_zz")]
    assert "link_2." in g
    assert len(bp.unidentifiable) + len(bp.regrouped) + bp.count == 60
    with pytest.raises(ValueError, match="unknown kinds"):
        dynid.base_parameters(r, include=("mass",))
