"""Generate notebooks/01_hand_eye_closed_form.ipynb with the shared builder, _build.py.

Run: ``.venv/bin/python notebooks/_make_01_hand_eye_closed_form.py``
"""

from _build import code, main, md

CELLS = [
    md(
        """
        # 01 · Closed-form hand-eye calibration

        **Conventions** (fixed once for the package, `docs/conventions.md`):

        * `T_a_b` is a 4x4 homogeneous transform mapping coordinates in frame `b` to frame `a`:
          `p_a = T_a_b @ p_b`. Stacks of poses have shape `(..., N, 4, 4)`.
        * Frames of the seed's rig: `{r}` robot base, `{h}` hand / flange, `{c}` tracker (camera),
          `{e}` marker cluster. `A_i = T_r_h(i)` (robot), `B_i = T_c_e(i)` (tracker), unknowns
          `X = T_h_e` and `Z = T_r_c`, with **`A_i X = Z B_i`**.
        * Relative motions `A_ij = A_i^-1 A_j`, `B_ij = B_i^-1 B_j` satisfy **`A_ij X = X B_ij`**
          (`hecal.batch.relative_motions`).
        * Quaternions are `wxyz` inside jaxlie; every file reader names its order
          (`quat_order="xyzw"` by default, as ROS and the ethz files). Units are SI; a reader takes
          millimetres only when told (`units="mm"`).
        * SE(3) tangents are jaxlie's `(translation, rotation)`; noise acts on the right,
          `T_measured = T_true @ exp(xi)`.
        """
    ),
    code(
        """
        import tempfile
        import time
        from pathlib import Path

        import jax

        jax.config.update("jax_enable_x64", True)
        import numpy as np

        import hecal
        from robocal import lie
        from hecal.data import synthetic

        def errors(T, T_true):
            return (np.degrees(float(lie.rotation_error(T, T_true))),
                    1e3 * float(lie.translation_error(T, T_true)))
        """
    ),
    md(
        """
        ## A synthetic problem with a known truth

        The seed's rig (TX90 flange, marker cluster 0.15 m away, Polaris 1.5 m from the base), 8
        poses with rotations up to 30 degrees, robot noise 0.01 mm / 0.001 deg, tracker noise
        0.25 mm / 0.02 deg.
        """
    ),
    code(
        """
        prob = synthetic.sample_problem(
            jax.random.PRNGKey(0), 8, rot_range=np.deg2rad(30.0),
            rot_A=1e-5, trans_A=1e-5, rot_B=np.deg2rad(0.02), trans_B=2.5e-4)
        A, B = np.asarray(prob.A), np.asarray(prob.B)  # A_i = T_r_h, B_i = T_c_e
        Am, Bm = hecal.batch.relative_motions(A, B, pairs="all")  # 28 motion pairs
        print("AX = XB methods:", hecal.batch.AXXB_METHODS)
        print(f"{'method':11s} {'rot err (deg)':>14s} {'trans err (mm)':>15s}")
        for m in hecal.batch.AXXB_METHODS:
            X = hecal.batch.solve_axxb(Am, Bm, method=m)
            print(f"{m:11s} {errors(X, prob.X)[0]:14.4f} {errors(X, prob.X)[1]:15.3f}")
        """
    ),
    code(
        """
        print("AX = ZB methods (absolute poses):", hecal.batch.AXZB_METHODS)
        for m in hecal.batch.AXZB_METHODS:
            X, Z = hecal.batch.solve_axzb(A, B, method=m)
            (rx, tx), (rz, tz) = errors(X, prob.X), errors(Z, prob.Z)
            print(f"{m:9s} X: {rx:.4f} deg {tx:.3f} mm   Z: {rz:.4f} deg {tz:.3f} mm")
        """
    ),
    md(
        """
        ## Diagnostics: how well do the motions determine X?

        Rotation angles, the spread of the rotation axes (0 = all parallel), the singular values
        of the linear rotation and translation systems, and the angle mismatch between the two
        sides (a noise estimate: the angles of `A_ij` and `B_ij` are equal without noise).
        """
    ),
    code(
        """
        d = hecal.motion_diagnostics(np.asarray(Am), np.asarray(Bm))
        print(d.summary())
        """
    ),
    md(
        """
        ## A degenerate case is refused

        A SCARA-like robot turning only about the vertical axis (planar motion): the translation
        of X along that axis is not observable, and rotations alone leave the rotation of X about
        it free. Ours raises and names the axis; OpenCV returns an answer without complaint.
        """
    ),
    code(
        """
        rng = np.random.default_rng(0)
        def rz(a):
            c, s = np.cos(a), np.sin(a)
            return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        T_base_gripper = np.stack([np.block([[rz(a), np.array([[x], [y], [0.4]])],
                                             [np.zeros((1, 3)), np.ones((1, 1))]])
                                   for a, x, y in rng.uniform([-1.5, -0.3, -0.3], [1.5, 0.3, 0.3], (8, 3))])
        X_true = np.asarray(prob.X)
        T_cam_target = np.linalg.inv(X_true) @ np.linalg.inv(T_base_gripper) @ np.asarray(prob.Z)
        try:
            hecal.calibrate_hand_eye(T_base_gripper, T_cam_target, setup="eye_in_hand")
        except ValueError as e:
            print("hecal refuses:", e)
        try:
            from experiments.opencv import calibrate_hand_eye  # the peer, its log silenced
            R, t = calibrate_hand_eye(*hecal.to_opencv(T_base_gripper),
                                      *hecal.to_opencv(T_cam_target), method="tsai")
            X_cv = hecal.from_opencv([R], [t])[0]
            print("OpenCV Tsai returns X off by %.1f deg, %.0f mm" % errors(X_cv, X_true))
        except ImportError:
            print("OpenCV is not installed (it is a test extra): skipping the comparison")
        """
    ),
    md(
        """
        ## Files: quaternion order and units are named, never guessed
        """
    ),
    code(
        """
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "poses.csv"
            hecal.write_pose_csv(path, np.arange(8) * 0.02, A, quat_order="xyzw", units="mm")
            print(path.read_text().splitlines()[0])
            print(path.read_text().splitlines()[1])
            t, A2 = hecal.read_pose_csv(path, quat_order="xyzw", units="mm")
            print("round trip error:", np.abs(A2 - A).max())
        """
    ),
    md(
        """
        ## Real data: the ethz robot arm with an SR300 camera

        `ethz-asl/hand_eye_calibration` (BSD-3-Clause). Its README names the files `poses_B_H`
        (hand in robot base) and `poses_W_E` (camera in target frame): so `A_i = T_B_H`,
        `B_i = T_W_E`, `X = T_H_E`, and in OpenCV's eye-in-hand terms `T_cam_target = T_W_E^-1`
        (`tests/hecal/test_hecal_realdata.py` checks the direction empirically: the other inversions
        leave residuals 20x larger). The two streams run at 50 and 30 Hz on different clocks:
        the hand stream is interpolated on SE(3) at the camera instants, after estimating the
        clock offset from the angular speeds. Eight poses spread over the recording are enough
        for a quick look; `python -m validation.hecal_ethz` does the full analysis.
        """
    ),
    code(
        """
        from experiments.data import require_data

        # ../shared/data or the fetched cache; without either a message here, an error in CI
        data = require_data("the ethz part of this notebook", "handeye/ethz_robot_arm_real")
        if data is not None:
            root = data / "handeye" / "ethz_robot_arm_real"
            th, H = hecal.read_pose_csv(root / "hand_base_link_sr300_hinge.csv", quat_order="xyzw")
            te, E = hecal.read_pose_csv(root / "eye_target_ir.csv", quat_order="xyzw")
            est = hecal.data.pairing.estimate_time_offset(th, H, te, E, search=0.5)
            print(f"clock offset {1e3 * est.offset:+.1f} ms (correlation {est.correlation:.2f})")
            p = hecal.pair_streams(th, H, te, E, time_offset=est.offset)
            idx = np.linspace(0, len(p.t) - 1, 8).round().astype(int)
            T_B_H, T_W_E = p.A[idx], p.B[idx]
            Ai, Bi = hecal.batch.relative_motions(T_B_H, T_W_E, pairs="all")
            Ai, Bi = np.asarray(Ai), np.asarray(Bi)
            print(hecal.motion_diagnostics(Ai, Bi).summary())
            for m in hecal.batch.AXXB_METHODS:
                X = np.asarray(hecal.calibrate_hand_eye(T_B_H, np.linalg.inv(T_W_E), method=m))
                L, R = Ai @ X, X @ Bi
                r = np.degrees(np.asarray(lie.rotation_error(L, R)))
                tr = 1e3 * np.asarray(lie.translation_error(L, R))
                print(f"{m:11s} t_X = {np.round(1e3 * X[:3, 3], 1)} mm, residual median "
                      f"{np.median(r):.2f} deg / {np.median(tr):.1f} mm")
        """
    ),
]


if __name__ == "__main__":
    main(__file__, CELLS)
