"""Forward kinematics and Jacobians of dynid.Robot against pytorch-kinematics (float64, 1e-9).

pytorch-kinematics parses URDF origins in float32 (``pytorch_kinematics.urdf._convert_transform``
builds its rotations from a float32 tensor, and its chains default to float32), which alone gives
1e-8 errors; the fixture below swaps in a float64 converter and float64 chain defaults so that
the comparison is at double precision.
Everything else (the chain, its forward kinematics and Jacobian) is pytorch-kinematics' own.
"""

import numpy as np
import pytest

import dynid
from dynid.model.urdf import robot_to_urdf

torch = pytest.importorskip("torch")
pk = pytest.importorskip("pytorch_kinematics")

N = 4
TOL = 1e-9
CASES = [
    # a URDF written by others, read as it is: UR5 of example-robot-data (no recorded data)
    ("ur5_robot.urdf", "tool0"),
    # the shared Panda URDF's text, from example-robot-data (dynid.models.panda_urdf): no
    # recorded data
    ("panda()", "panda_link8"),
    ("tx90()", "tool0"),  # the shipped model through dynid's URDF export: no recorded data
]


def _robot_and_urdf(request, fname):
    """(dynid robot, URDF bytes for pytorch-kinematics) of a case."""
    if fname == "tx90()":
        robot = dynid.models.tx90()
        return robot, robot_to_urdf(robot).encode()
    if fname == "panda()":
        return dynid.models.panda(), request.getfixturevalue("panda_urdf").encode()
    path = request.getfixturevalue("ur5_urdf_path")
    return dynid.robot_from_urdf(path), path.read_bytes()


@pytest.fixture()
def pk64(monkeypatch):
    import pytorch_kinematics.transforms as tf
    import pytorch_kinematics.urdf as pku

    def convert(origin):
        if origin is None:
            return tf.Transform3d(dtype=torch.float64)
        rpy = torch.tensor(origin.rpy, dtype=torch.float64)
        return tf.Transform3d(
            rot=tf.quaternion_from_euler(rpy, "sxyz"),
            pos=torch.tensor(origin.xyz, dtype=torch.float64),
            dtype=torch.float64,
        )

    class Chain64(pku.chain.Chain):
        def __init__(self, root_frame, dtype=torch.float64, device="cpu"):
            super().__init__(root_frame, dtype=dtype, device=device)

    class SerialChain64(pku.chain.SerialChain):
        def __init__(self, chain, end_frame_name, root_frame_name="", **kwargs):
            kwargs.setdefault("dtype", torch.float64)
            super().__init__(chain, end_frame_name, root_frame_name, **kwargs)

    monkeypatch.setattr(pku, "_convert_transform", convert)
    monkeypatch.setattr(pku.chain, "Chain", Chain64)
    monkeypatch.setattr(pku.chain, "SerialChain", SerialChain64)
    return pk


def _q(robot, seed=0):
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    return np.random.default_rng(seed).uniform(lo, hi, size=(N, robot.n_joints))


@pytest.mark.parametrize("fname,end", CASES)
def test_forward_kinematics_matches_pytorch_kinematics(request, pk64, fname, end):
    robot, data = _robot_and_urdf(request, fname)
    chain = pk64.build_chain_from_urdf(data).to(dtype=torch.float64)
    assert chain.get_joint_parameter_names() == list(robot.joint_names)
    q = _q(robot)
    ref = chain.forward_kinematics(torch.tensor(q))
    T = np.asarray(robot.forward_kinematics(q))
    assert T.shape == (N, robot.n_joints, 4, 4)
    for i, link in enumerate(robot.link_names):
        np.testing.assert_allclose(T[:, i], ref[link].get_matrix().numpy(), atol=TOL)
    # merged fixed links are kept as named frames
    for frame in robot.frame_names:
        np.testing.assert_allclose(
            robot.frame_pose(q, frame), ref[frame].get_matrix().numpy(), atol=TOL
        )
    # single state
    np.testing.assert_allclose(robot.forward_kinematics(q[0]), T[0], atol=1e-15)


@pytest.mark.parametrize("fname,end", CASES)
def test_jacobian_matches_pytorch_kinematics(request, pk64, fname, end):
    robot, data = _robot_and_urdf(request, fname)
    q = _q(robot, seed=1)
    for target in (end, robot.link_names[-2]):
        serial = pk64.build_serial_chain_from_urdf(data, target).to(dtype=torch.float64)
        n_chain = len(serial.get_joint_parameter_names())
        J_ref = serial.jacobian(torch.tensor(q[:, :n_chain])).numpy()
        J = np.asarray(robot.jacobian(q, target))
        np.testing.assert_allclose(J[..., :n_chain], J_ref, atol=TOL)
        np.testing.assert_allclose(J[..., n_chain:], 0.0, atol=0)


def test_jacobian_is_the_derivative_of_forward_kinematics():
    """On the shipped PUMA (DH frames): J qd equals the forward-mode derivative of the flange
    pose along qd (linear rows: d p, angular rows: vee(dR R^T)), and central differences."""
    import jax

    robot = dynid.models.puma560()
    q = _q(robot, seed=2)
    qd = np.random.default_rng(3).normal(size=q.shape)
    J = np.asarray(robot.jacobian(q, "dh_6"))
    T, dT = jax.jvp(lambda x: robot.frame_pose(x, "dh_6"), (q,), (qd,))
    T, dT = np.asarray(T), np.asarray(dT)
    Jqd = np.einsum("nij,nj->ni", J, qd)
    np.testing.assert_allclose(Jqd[:, :3], dT[:, :3, 3], atol=1e-12)
    Om = dT[:, :3, :3] @ np.swapaxes(T[:, :3, :3], 1, 2)
    np.testing.assert_allclose(
        Jqd[:, 3:], np.stack([Om[:, 2, 1], Om[:, 0, 2], Om[:, 1, 0]], 1), atol=1e-12
    )
    h = 1e-6
    fd = (
        np.asarray(robot.frame_pose(q + h * qd, "dh_6"))[:, :3, 3]
        - np.asarray(robot.frame_pose(q - h * qd, "dh_6"))[:, :3, 3]
    ) / (2 * h)
    np.testing.assert_allclose(Jqd[:, :3], fd, atol=1e-8)
