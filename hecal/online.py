r"""Calibration that follows the poses as they are taken, and suggests the next one.

:class:`OnlineCalibration` keeps the measured pose pairs. After each :meth:`~OnlineCalibration.add`
it returns the maximum-likelihood estimate of all the poses so far with its Laplace covariance
(an incremental, re-linearised ML): the first time the motions determine X and Z
(``hecal.checks.diagnostics.check_observability``) from ``hecal.calibrate``'s closed form and
convention check, afterwards from the previous estimate (``hecal.calibrate(..., start=)``), whose
Gauss-Newton steps converge in a few iterations because one new pose moves the optimum by a fraction
of its standard deviation. The result is therefore the batch estimate of the same poses (the tests
check it to a small fraction of a standard deviation), not a filter's approximation of it; the work
per pose grows with the number of poses, which at the tens of poses of a calibration is milliseconds
once the size bucket's programs are compiled (``hecal.ml.padding``).

:meth:`~OnlineCalibration.suggest` plans the next pose among candidates at the current estimate
(``hecal.plan_poses`` with the poses taken so far), or at a prior ``(X, Z)`` before there is one.
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Float

from hecal.calibration import calibrate
from hecal.checks.diagnostics import check_observability
from hecal.closed_form.solvers import relative_motions
from hecal.errors import DegenerateMotionError
from hecal.estimate import Estimate
from hecal.ml.noise import NoiseModel
from hecal.planning.design import PLANNING_SETUPS, Plan, plan_poses
from hecal.problem import Problem, build
from hecal.setups import ARGUMENTS
from robocal import lie

__all__ = ["OnlineCalibration"]


class OnlineCalibration:
    """Pose pairs as they arrive, the ML estimate after each, and the next pose to take.

    ``setup``: ``"eye_to_hand"`` (the knee rig), ``"eye_in_hand"`` or ``"robot_world"``.
    ``noise``: the ``hecal.NoiseModel`` of the robot (A part) and sensor (B part) poses, one model
    for every pose (rad, m); it must be stated (planning and the covariance need it).
    ``prior``: ``(X, Z)`` for :meth:`suggest` before the poses determine an estimate.
    ``calibrate_options``: passed to ``hecal.calibrate`` (``method``, ``robust``, ...).

    Attributes:
        estimate: the current ``hecal.Estimate`` (``None`` until the data determine X and Z).
        problem: the ``hecal.Problem`` of the poses so far (``None`` below 3 poses).
    """

    def __init__(
        self,
        setup: str = "eye_to_hand",
        noise: NoiseModel | None = None,
        prior: tuple | None = None,
        **calibrate_options,
    ):
        if setup not in PLANNING_SETUPS:
            raise ValueError(f"setup={setup!r}; use one of {', '.join(PLANNING_SETUPS)}.")
        if not isinstance(noise, NoiseModel) or bool(noise.is_unspecified):
            raise ValueError(
                "OnlineCalibration needs the noise model of the poses: noise=hecal.NoiseModel("
                "rot_A=..., trans_A=..., rot_B=..., trans_B=...) (rad, m)."
            )
        if prior is not None:
            if len(prior) != 2:
                raise ValueError("prior must be (X, Z), two 4x4 poses in the setup's frames.")
            prior = (lie.check_poses(prior[0], "prior X"), lie.check_poses(prior[1], "prior Z"))
        self.setup, self.noise, self.prior = setup, noise, prior
        self.options = calibrate_options
        self._robot: list[np.ndarray] = []
        self._sensor: list[np.ndarray] = []
        self.estimate: Estimate | None = None
        self.problem: Problem | None = None

    @property
    def n(self) -> int:
        """Number of pose pairs added."""
        return len(self._robot)

    @property
    def T_robot(self) -> Float[np.ndarray, "N 4 4"]:
        """The robot poses added so far."""
        return np.stack(self._robot) if self._robot else np.zeros((0, 4, 4))

    @property
    def T_sensor(self) -> Float[np.ndarray, "N 4 4"]:
        """The sensor poses added so far."""
        return np.stack(self._sensor) if self._sensor else np.zeros((0, 4, 4))

    def add(self, T_robot: Float[np.ndarray, "4 4"], T_sensor: Float[np.ndarray, "4 4"]):
        """Add one pose pair (``T_base_gripper`` and the sensor's pose, as the setup's builder
        takes them); return the estimate of all the poses so far, ``None`` while they do not
        determine X and Z."""
        names = ARGUMENTS[self.setup]
        T_robot = lie.check_poses(T_robot, names[0])
        T_sensor = lie.check_poses(T_sensor, names[1])
        if T_robot.shape != (4, 4) or T_sensor.shape != (4, 4):
            raise ValueError(
                f"add takes one pose pair, {names[0]} and {names[1]} of shape (4, 4); got "
                f"{T_robot.shape} and {T_sensor.shape} (add them one at a time)."
            )
        self._robot.append(T_robot)
        self._sensor.append(T_sensor)
        if self.n < 3:
            return None
        self.problem = build(self.setup, self.T_robot, self.T_sensor, self.noise)
        if self.estimate is None:
            try:
                check_observability(*relative_motions(self.problem.A, self.problem.B, "star"))
            except DegenerateMotionError:
                return None  # not yet: more poses will determine X and Z
            self.estimate = calibrate(self.problem, **self.options)
        else:
            start = (self.estimate.X, self.estimate.Z)
            self.estimate = calibrate(self.problem, start=start, **self.options)
        return self.estimate

    def suggest(
        self, candidates: Float[np.ndarray, "M 4 4"], criterion: str = "d", **plan_options
    ) -> Plan:
        """The next pose among ``candidates`` (robot poses, m): ``hecal.plan_poses`` of one pose
        at the current estimate (or the prior), continuing from the poses taken. The index is
        ``plan.indices[0]``; ``plan.std[0]`` the predicted standard deviations after it."""
        if self.estimate is not None:
            X, Z = np.asarray(self.estimate.X), np.asarray(self.estimate.Z)
        elif self.prior is not None:
            X, Z = self.prior
        else:
            raise ValueError(
                f"no estimate yet ({self.n} poses do not determine X and Z) and no prior: "
                "construct OnlineCalibration(..., prior=(X, Z)) with a rough X and Z (the "
                "drawings, a tape measure) to plan the first poses."
            )
        taken = self.T_robot if self.n else None
        n = plan_options.pop("n", 1)
        return plan_poses(
            candidates,
            X,
            Z,
            self.noise,
            n,
            setup=self.setup,
            criterion=criterion,
            taken=taken,
            **plan_options,
        )
