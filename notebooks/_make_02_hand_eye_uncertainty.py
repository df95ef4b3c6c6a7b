"""Generate notebooks/02_hand_eye_uncertainty.ipynb with the shared builder, _build.py.

Run: ``.venv/bin/python notebooks/_make_02_hand_eye_uncertainty.py``
"""

from _build import code, main, md

CELLS = [
    md(
        """
        # 02 · Hand-eye uncertainty: refinement, robustness, covariance vs bound vs posterior

        The closed forms of notebook 01 give X and Z; here we ask **how sure** we are.

        * `hecal.eye_to_hand(T_base_gripper, T_cam_target, noise=...)` builds the `hecal.Problem`:
          the poses as measured and their noise (`hecal.NoiseModel`, standard deviations in rad
          and m of the right perturbation `T_measured = T_true @ exp(xi)`, A part on the robot
          poses, B part on the tracker poses), carried through any inversion the setup takes.
        * `hecal.calibrate(problem)` checks the conventions and the motions, starts from a closed
          form, solves the maximum-likelihood problem of `A_k X = Z B_k` by Levenberg-Marquardt on
          the tangent space, and returns a `hecal.Estimate` with the **Laplace covariance** of
          `delta` in `T_true = T_est @ exp(delta)` (12x12: X then Z, each (translation, rotation))
          and the chi-square of its residuals against the stated noise.
        * `hecal.crlb` is the **Cramer-Rao bound** for the true poses and the noise model: no
          unbiased estimator does better.
        * `hecal.posterior` samples the **posterior** of `delta` with emcee (vectorised, jitted
          log-probability), reporting autocorrelation time, acceptance and a warning when the
          chain is too short.

        The problem is the seed's rig (`experiments/default.py`): a robot holds a marker cluster tracked by a
        Polaris-like tracker (eye-to-hand: `A = T_r_h`, `B = T_c_e`, `X = T_h_e`, `Z = T_r_c`).
        """
    ),
    code(
        """
        import warnings

        import jax

        jax.config.update("jax_enable_x64", True)
        import numpy as np

        import hecal
        from robocal import lie
        from hecal.data import synthetic

        # The default study's noise: robot 0.1 mrad / 0.1 mm, tracker 2 mrad / 0.25 mm.
        noise_kw = dict(rot_A=1e-4, trans_A=1e-4, rot_B=2e-3, trans_B=2.5e-4)
        noise = hecal.NoiseModel(**noise_kw)
        prob = synthetic.sample_problem(jax.random.PRNGKey(0), 20, rot_range=np.deg2rad(30.0),
                                        trans_range=0.1, **noise_kw)
        A, B = np.asarray(prob.A), np.asarray(prob.B)  # T_base_gripper, T_cam_target
        problem = hecal.eye_to_hand(A, B, noise=noise)


        def errors(X, Z):
            return (f"X: {np.degrees(float(lie.rotation_error(X, prob.X))):.4f} deg, "
                    f"{1e3 * float(lie.translation_error(X, prob.X)):.3f} mm | "
                    f"Z: {np.degrees(float(lie.rotation_error(Z, prob.Z))):.4f} deg, "
                    f"{1e3 * float(lie.translation_error(Z, prob.Z)):.3f} mm")
        """
    ),
    md("## Closed form, then maximum-likelihood refinement"),
    code(
        """
        cf = hecal.calibrate(problem, method="shah", refine=False)
        est = hecal.calibrate(problem)
        print("closed form (Shah):", errors(cf.X, cf.Z))
        print("ML refinement:     ", errors(est.X, est.Z), "| converged:", bool(est.converged))
        print(f"chi2 {float(est.chi2):.1f} for {int(est.dof)} degrees of freedom "
              f"(p = {float(est.chi2_pvalue()):.2f}): the data fit the stated noise")
        sd = np.sqrt(np.diag(np.asarray(est.covariance)))
        print("Laplace std of X: translation (mm)", np.round(1e3 * sd[:3], 3),
              "rotation (deg)", np.round(np.degrees(sd[3:6]), 4))
        """
    ),
    md(
        """
        ## The screw registration: near the bound without iterating

        `method="screw"` registers the screw axes of the motions (Chen 1991, Fassi & Legnani
        2005), each weighted by its covariance under the problem's noise: a small rotation
        leaves its axis poorly determined and gets little weight, where the classic closed forms
        weight every motion alike. `hecal.screw_consistency` compares the angle and the
        displacement of each motion pair on both sides, which no X can change, before any
        solver runs.
        """
    ),
    code(
        """
        screw = hecal.calibrate(problem, method="screw", refine=False)
        park = hecal.calibrate(problem, method="park", refine=False)
        print("closed form (screw):", errors(screw.X, screw.Z))
        print("closed form (Park): ", errors(park.X, park.Z))
        check = hecal.screw_consistency(problem)
        print("X-free consistency:", "no pose flagged" if check.ok else check)
        """
    ),
    md(
        """
        ## Robustness: 20 % gross outliers

        Four of the twenty tracker poses are moved by about 5 cm and 10 degrees (a marker swap,
        a reflection). The plain closed form and the plain ML estimate follow them; the robust
        estimate (`robust="cauchy"`: a Cauchy loss on each pose's whitened residual block,
        started from the contaminated closed form) does not. (`robust="ransac"`, consensus over
        minimal pose sets, is the option when even the start is unusable.)
        """
    ),
    code(
        """
        rng = np.random.default_rng(1)
        bad = rng.choice(20, size=4, replace=False)
        Bo = B.copy()
        kick = np.concatenate([rng.normal(0, 0.05, (4, 3)), rng.normal(0, np.deg2rad(10), (4, 3))], 1)
        Bo[bad] = B[bad] @ np.asarray(lie.exp(kick))
        bad_problem = hecal.eye_to_hand(A, Bo, noise=noise)
        Xc, Zc = hecal.batch.solve_axzb(A, Bo, method="shah")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the chi-square says the data do not fit the noise
            plain = hecal.calibrate(bad_problem, start=(Xc, Zc))
        robust = hecal.calibrate(bad_problem, start=(Xc, Zc), robust="cauchy")
        print("closed form, outliers:", errors(Xc, Zc))
        print("plain ML, outliers:   ", errors(plain.X, plain.Z))
        print("robust (Cauchy):      ", errors(robust.X, robust.Z))
        print("outlier-free ML:      ", errors(est.X, est.Z))
        """
    ),
    md(
        """
        ## Covariance vs Cramer-Rao bound vs posterior

        The bound uses the *true* poses and transforms; the Laplace covariance the estimate and
        the measured poses; the posterior the likelihood itself. At this noise the three should
        agree to within the Monte Carlo error of the short chain.
        """
    ),
    code(
        """
        truth = hecal.eye_to_hand(prob.A_true, prob.B_true, noise=noise)
        bound = np.asarray(hecal.crlb(truth, prob.X, prob.Z))
        post = hecal.posterior(est, problem, n_samples=48 * 400, burn=100, seed=0)
        print(f"emcee: {post.tangent.shape[0]} samples, acceptance {post.acceptance_fraction:.2f}, "
              f"tau max {post.autocorr_time.max():.0f} steps, chain too short: {post.chain_too_short}")
        labels = [f"{T}.{c}" for T in "XZ" for c in ("tx", "ty", "tz", "rx", "ry", "rz")]
        unit = np.array([1e3, 1e3, 1e3, np.degrees(1), np.degrees(1), np.degrees(1)] * 2)
        print(f"{'':6s} {'Laplace':>9s} {'CRLB':>9s} {'posterior':>9s}   (std, mm or deg)")
        for i, name in enumerate(labels):
            print(f"{name:6s} {unit[i] * np.sqrt(est.covariance[i, i]):9.4f} "
                  f"{unit[i] * np.sqrt(bound[i, i]):9.4f} {unit[i] * np.sqrt(post.covariance[i, i]):9.4f}")
        """
    ),
    code(
        """
        import corner
        import matplotlib.pyplot as plt

        data = post.tangent[:, :6] * unit[:6]
        fig = corner.corner(data, labels=["dx mm", "dy mm", "dz mm", "wx deg", "wy deg", "wz deg"],
                            quantiles=[0.025, 0.5, 0.975], plot_datapoints=False)
        fig.suptitle("posterior of X: delta in T = X_est exp(delta)")
        plt.show()
        """
    ),
    md(
        """
        **Reading it.** The robust estimate keeps the outlier-free accuracy; the three
        uncertainty measures agree at this noise level, so the Laplace covariance (free with
        the refinement) is the error bar to report, the posterior confirms it when the problem
        is less well conditioned (small rotations, large noise), and the bound says how far any
        method could go. `validation/hecal_coverage.py` checks over 500 trials that
        the 95 % regions contain the truth 95 % of the time; `hecal calibrate` does all of this
        from two pose files and writes an HTML report with the corner plot.
        """
    ),
]


if __name__ == "__main__":
    main(__file__, CELLS)
