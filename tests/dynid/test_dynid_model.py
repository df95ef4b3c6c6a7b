"""Robot models: URDF and DH loading, the shipped models, parameter layout and refusals."""

import json

import jax
import numpy as np
import pytest

import dynid
from dynid.model.urdf import robot_to_urdf

LINK = """
  <link name="{name}">
    <inertial>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <mass value="{mass}"/>
      <inertia ixx="{ixx}" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>"""

JOINT = """
  <joint name="{name}" type="{type}">
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
    <parent link="{parent}"/>
    <child link="{child}"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" effort="10" velocity="2"/>
  </joint>"""


def _urdf(links, joints):
    return '<?xml version="1.0"?>\n<robot name="t">' + "".join(links) + "".join(joints) + "</robot>"


def _write(tmp_path, text):
    p = tmp_path / "robot.urdf"
    p.write_text(text)
    return p


def _good_links(**over):
    base = '<link name="base"/>'
    l1 = LINK.format(name="l1", mass=1.0, ixx=0.01)
    l2 = LINK.format(name="l2", mass=1.0, ixx=0.01)
    return [base, over.get("l1", l1), over.get("l2", l2)]


def _good_joints(**over):
    j1 = JOINT.format(name="j1", type="revolute", parent="base", child="l1")
    j2 = JOINT.format(name="j2", type="revolute", parent="l1", child="l2")
    return [over.get("j1", j1), over.get("j2", j2)]


def test_small_urdf_loads_with_names_limits_and_layout(tmp_path):
    robot = dynid.robot_from_urdf(_write(tmp_path, _urdf(_good_links(), _good_joints())))
    assert robot.n_joints == 2
    assert robot.joint_names == ("j1", "j2")
    assert robot.link_names == ("l1", "l2")
    np.testing.assert_allclose(robot.lower, [-1, -1])
    np.testing.assert_allclose(robot.effort_limit, [10, 10])
    assert len(robot.parameters) == 28 == len(robot.parameter_names)
    assert robot.parameter_names[:10] == tuple(
        f"l1.{k}"
        for k in ("m", "m_cx", "m_cy", "m_cz", "I_xx", "I_xy", "I_yy", "I_xz", "I_yz", "I_zz")
    )
    assert robot.parameter_names[20:24] == ("j1.Ia", "j1.fv", "j1.fc", "j1.fo")
    # parallel axis: COM at z = 0.1, m = 1 -> I_xx = 0.01 + 0.01, m c_z = 0.1
    np.testing.assert_allclose(robot.parameters[:10], [1, 0, 0, 0.1, 0.02, 0, 0.02, 0, 0, 0.01])
    # with_parameters round trip, wrong length refused
    p = np.arange(28.0)
    np.testing.assert_array_equal(robot.with_parameters(p).parameters, p)
    with pytest.raises(ValueError, match="expected \\(28,\\)"):
        robot.with_parameters(np.zeros(27))


def test_fixed_joint_is_merged_with_its_inertia_moved(tmp_path):
    """A fixed child with rotated inertial origin equals one link carrying the sum (checked
    through the spatial inertia: same inverse dynamics as Pinocchio's own merge)."""
    pin = pytest.importorskip("pinocchio")
    tool = """
  <link name="tool">
    <inertial>
      <origin xyz="0.05 0.02 0.03" rpy="0.3 -0.2 0.5"/>
      <mass value="0.7"/>
      <inertia ixx="0.004" ixy="0.0005" ixz="0" iyy="0.003" iyz="0.0002" izz="0.002"/>
    </inertial>
  </link>"""
    fixed = """
  <joint name="tool_fixed" type="fixed">
    <origin xyz="0.1 0 0.3" rpy="0.4 0.1 -0.7"/>
    <parent link="l2"/>
    <child link="tool"/>
  </joint>"""
    text = _urdf(_good_links() + [tool], _good_joints() + [fixed])
    robot = dynid.robot_from_urdf(_write(tmp_path, text))
    assert robot.n_joints == 2 and robot.frame_names == ("tool",)
    model = pin.buildModelFromXML(text)
    pin_params = np.concatenate([model.inertias[i].toDynamicParameters() for i in (1, 2)])
    np.testing.assert_allclose(robot.parameters[:20], pin_params, atol=1e-12)


@pytest.mark.parametrize(
    "links,joints,match",
    [
        (
            _good_links(),
            _good_joints(j2=JOINT.format(name="j2", type="floating", parent="l1", child="l2")),
            "joint 'j2'.*floating",
        ),
        (
            _good_links(),
            _good_joints(j2=JOINT.format(name="j2", type="planar", parent="l1", child="l2")),
            "joint 'j2'.*planar",
        ),
        (_good_links(l2='<link name="l2"/>'), _good_joints(), "link 'l2'.*no <inertial>"),
        (
            _good_links(l2=LINK.format(name="l2", mass=-1.0, ixx=0.01)),
            _good_joints(),
            "link 'l2'.*negative mass",
        ),
        (
            _good_links(l2=LINK.format(name="l2", mass=1.0, ixx=-0.01)),
            _good_joints(),
            "link 'l2'.*positive semi-definite",
        ),
        (
            _good_links(l2=LINK.format(name="l2", mass=1.0, ixx=0.05)),
            _good_joints(),
            "link 'l2'.*triangle inequality",
        ),
        (
            _good_links(),
            _good_joints() + [JOINT.format(name="j3", type="revolute", parent="base", child="l2")],
            "link 'l2'.*two joints.*closed",
        ),
    ],
    ids=[
        "floating",
        "planar",
        "no-inertial",
        "negative-mass",
        "not-psd",
        "triangle",
        "closed-loop",
    ],
)
def test_bad_urdf_refused_naming_link_or_joint(tmp_path, links, joints, match):
    with pytest.raises(ValueError, match=match):
        dynid.robot_from_urdf(_write(tmp_path, _urdf(links, joints)))


_TWO_INERTIALS = LINK.replace("</link>", "<inertial><mass value='1'/></inertial></link>")


@pytest.mark.parametrize(
    "text,match",
    [
        ("<robot name='t'><link name='a'>", "could not parse URDF"),
        ("<model name='t'/>", "root element is <model>"),
        (
            _urdf(_good_links(l2=_TWO_INERTIALS.format(name="l2", mass=1.0, ixx=0.01)), []),
            "link 'l2'.*<inertial> given multiple times",
        ),
        (
            _urdf(
                _good_links(
                    l2=LINK.format(name="l2", mass=1.0, ixx=0.01).replace('<mass value="1.0"/>', "")
                ),
                _good_joints(),
            ),
            "link 'l2'.*needs a <mass",
        ),
        (
            _urdf(
                _good_links(),
                _good_joints(
                    j2=JOINT.format(name="j2", type="revolute", parent="l1", child="l2").replace(
                        '<axis xyz="0 1 0"/>', '<axis xyz="0 1"/>'
                    )
                ),
            ),
            "joint 'j2'.*three numbers",
        ),
        (
            _urdf(
                _good_links(),
                _good_joints(
                    j2=JOINT.format(name="j2", type="revolute", parent="l1", child="l2").replace(
                        ' effort="10"', ""
                    )
                ),
            ),
            "joint 'j2'.*<limit> needs the attribute 'effort'",
        ),
        (_urdf(_good_links() + ['<link name="l1"/>'], _good_joints()), "link 'l1'.*multiple times"),
    ],
    ids=["malformed", "not-robot", "two-inertials", "no-mass", "short-axis", "no-effort", "dup"],
)
def test_malformed_urdf_refused(text, match):
    with pytest.raises(ValueError, match=match):
        dynid.robot_from_urdf(text)


def test_urdf_read_without_torch(tmp_path):
    # the base install reads URDF with the standard library: no torch imported on the way
    import os
    import subprocess
    import sys

    path = _write(tmp_path, _urdf(_good_links(), _good_joints()))
    code = (
        "import sys, dynid; r = dynid.robot_from_urdf(sys.argv[1]); assert r.n_joints == 2; "
        "bad = [m for m in ('torch', 'pytorch_kinematics') if m in sys.modules]; "
        "assert not bad, bad"
    )
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    subprocess.run([sys.executable, "-c", code, str(path)], check=True, env=env, timeout=120)


def test_continuous_joint_is_revolute_without_limits(tmp_path):
    j2 = JOINT.format(name="j2", type="continuous", parent="l1", child="l2")
    robot = dynid.robot_from_urdf(_write(tmp_path, _urdf(_good_links(), _good_joints(j2=j2))))
    assert robot.joint_types == ("revolute", "revolute")
    assert np.isinf(robot.upper[1]) and np.isinf(robot.lower[1])


def test_shared_urdfs_load(shared_data):
    tx90 = dynid.robot_from_urdf(shared_data / "robots" / "staubli_tx90.urdf")
    assert tx90.n_joints == 6
    assert set(tx90.frame_names) == {"base", "flange", "tool0"}
    np.testing.assert_allclose(tx90.effort_limit, [318, 166, 76, 34, 29, 11])


def test_registry_panda_loads(panda_robot):
    """The Panda of example-robot-data (the shared Panda URDF: see the next tests)."""
    panda = panda_robot
    assert panda.n_joints == 7
    np.testing.assert_allclose(panda.viscous, 0.003)  # <dynamics damping>
    assert panda.frame_names == ("panda_link8",)  # the flange; the hand is cut off


def test_registry_panda_urdf_is_the_shared_file_byte_for_byte(panda_urdf):
    """Without the data folder: the digest of the shared file (its README), the hand's links
    and joints gone, the source inside the installed distribution."""
    import hashlib
    import sysconfig
    from importlib import metadata
    from pathlib import Path

    digest = hashlib.sha256(panda_urdf.encode()).hexdigest()
    assert digest == dynid.models.PANDA_URDF_SHA256
    for name in ("panda_hand", "panda_leftfinger", "panda_finger_joint", "panda_hand_tcp"):
        assert name not in panda_urdf
    src = Path(dynid.models.panda_source()).resolve()
    assert src.parts[-3:] == ("panda_description", "urdf", "panda.urdf")
    purelib = Path(sysconfig.get_paths()["purelib"]).resolve()
    assert src.is_relative_to(purelib) or src.is_relative_to(
        Path(sysconfig.get_paths()["platlib"]).resolve()
    )
    assert metadata.metadata("example-robot-data")["License-Expression"] == "BSD-3-Clause"


def test_registry_panda_equals_the_shared_urdf(shared_data, panda_robot):
    """Same joints, frames and tree, the same inertial (and every other) parameter to 1e-12,
    the same kinematics as the Panda read from the data folder."""
    ref = dynid.robot_from_urdf(shared_data / "robots" / "panda_gaz_nohand.urdf")
    ours = panda_robot
    assert ours.joint_names == ref.joint_names and ours.link_names == ref.link_names
    la, ta = jax.tree_util.tree_flatten(ours)
    lb, tb = jax.tree_util.tree_flatten(ref)
    assert ta == tb  # names, tree, frames
    for a, b in zip(la, lb, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-12)
    np.testing.assert_allclose(ours.inertial, ref.inertial, rtol=0, atol=1e-12)
    q = np.random.default_rng(0).uniform(ref.lower, ref.upper, size=(4, ref.n_joints))
    np.testing.assert_allclose(
        ours.forward_kinematics(q), ref.forward_kinematics(q), rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(
        ours.frame_pose(q, "panda_link8"), ref.frame_pose(q, "panda_link8"), rtol=0, atol=1e-12
    )
    text = (shared_data / "robots" / "panda_gaz_nohand.urdf").read_text()
    assert dynid.models.panda_urdf() == text


def test_panda_without_its_package_names_the_fix(monkeypatch):
    from importlib import metadata

    def missing(name):
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(dynid.models.metadata, "distribution", missing)
    with pytest.raises(ImportError, match=r"pip install example-robot-data.*robocal\[test\]"):
        dynid.models.panda()

    class Empty:  # installed, but without the Panda's file
        version, files = "0.0", []

    monkeypatch.setattr(dynid.models.metadata, "distribution", lambda name: Empty())
    with pytest.raises(ImportError, match=r"0\.0 is installed but holds no .*panda\.urdf"):
        dynid.models.panda_urdf()


def test_shipped_tx90_equals_the_shared_urdf(shared_data):
    ours = dynid.models.tx90()
    ref = dynid.robot_from_urdf(shared_data / "robots" / "staubli_tx90.urdf")
    la, ta = jax.tree_util.tree_flatten(ours)
    lb, tb = jax.tree_util.tree_flatten(ref)
    assert ta == tb  # names, tree, frames
    for a, b in zip(la, lb, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    doc = json.loads(dynid.models.data_path("staubli_tx90.json").read_text())
    assert "Apache-2.0" in doc["license"] and "ros-industrial" in doc["source"]


def test_shipped_puma560_data_and_dh_round_trip():
    puma = dynid.models.puma560()
    doc = json.loads(dynid.models.data_path("puma560.json").read_text())
    assert "Armstrong" in doc["source"] and "Corke" in doc["source"]
    # motor reflection: Ia = Jm G^2 (Corke: Jm = 200e-6, G = -62.6111 for joint 1)
    np.testing.assert_allclose(puma.armature[0], 200e-6 * 62.6111**2)
    np.testing.assert_allclose(puma.viscous[0], 1.48e-3 * 62.6111**2)
    # the exported URDF reloads to the same model (physical checks off: link 1 has no mass)
    again = dynid.robot_from_urdf(robot_to_urdf(puma), check_inertials=False)
    np.testing.assert_allclose(again.T_parent_joint, puma.T_parent_joint, atol=1e-12)
    np.testing.assert_allclose(again.parameters[:60], puma.parameters[:60], atol=1e-12)
    with pytest.raises(ValueError, match="link 'link_1'.*zero mass"):
        dynid.robot_from_urdf(robot_to_urdf(puma))


def test_standard_and_modified_dh_on_a_planar_arm():
    """Planar 2R arm (links 0.5, 0.3): the standard table's frame 2 is the tip, the modified
    (Craig) table's frame 2 is the elbow on joint 2's axis; both against closed forms."""
    std = dynid.robot_from_dh([[0, 0, 0.5, 0], [0, 0, 0.3, 0]])
    mod = dynid.robot_from_dh([[0, 0, 0, 0], [0, 0, 0.5, 0]], modified=True)
    q = np.array([[0.3, -0.7], [1.2, 0.4]])
    T_std = np.asarray(std.frame_pose(q, "dh_2"))
    T_mod = np.asarray(mod.frame_pose(q, "dh_2"))
    x = 0.5 * np.cos(q[:, 0]) + 0.3 * np.cos(q.sum(1))
    y = 0.5 * np.sin(q[:, 0]) + 0.3 * np.sin(q.sum(1))
    np.testing.assert_allclose(T_std[:, 0, 3], x, atol=1e-14)
    np.testing.assert_allclose(T_std[:, 1, 3], y, atol=1e-14)
    # modified frame 2 sits on joint 2's axis: the elbow, at 0.5 (cos q1, sin q1)
    np.testing.assert_allclose(T_mod[:, 0, 3], 0.5 * np.cos(q[:, 0]), atol=1e-14)
    np.testing.assert_allclose(T_mod[:, 1, 3], 0.5 * np.sin(q[:, 0]), atol=1e-14)


@pytest.fixture(scope="module")
def tx90():
    return dynid.models.tx90()


@pytest.mark.parametrize("method", ["inverse_dynamics", "regressor"])
def test_bad_states_refused(tx90, method):
    f = getattr(tx90, method)
    good = np.zeros((8, 6))
    with pytest.raises(ValueError, match=r"qd has shape \(8, 5\); expected \(6,\) or \(N, 6\)"):
        f(good, np.zeros((8, 5)), good)
    bad = good.copy()
    bad[2, 3] = np.nan
    with pytest.raises(ValueError, match=r"qdd contains NaN.*index \(2, 3\)"):
        f(good, good, bad)
    with pytest.raises(ValueError, match="different numbers of samples"):
        f(good, good, np.zeros((3, 6)))
    with pytest.raises(ValueError, match=r"q has shape \(8, 6, 1\)"):
        f(good[..., None], good, good)


def test_single_state_and_batch_agree(tx90):
    rng = np.random.default_rng(0)
    q, qd, qdd = rng.normal(size=(3, 8, 6))
    tau = np.asarray(tx90.inverse_dynamics(q, qd, qdd))
    np.testing.assert_allclose(tx90.inverse_dynamics(q[1], qd[1], qdd[1]), tau[1], atol=1e-12)
