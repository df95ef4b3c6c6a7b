"""Every closed-form solver on the default scenario (:mod:`experiments.default`): a table of errors.

The seed's rig (a TX90 holding a specimen, a fixed Polaris tracking a marker cluster on it) with
small rotations: ``hecal.batch.sample_problem`` with rotations up to 10 degrees, N = 30
poses, tracker noise 0.25 mm / 1e-3 rad on ``B = T_c_e`` and robot noise 0.05 mm / 1e-4 rad on
``A = T_r_h`` (right perturbations, per axis). For each of ``trials`` independent draws:

* ``A_ij X = X B_ij`` solvers (``hecal.batch.AXXB_METHODS``) on all ``N (N - 1) / 2`` motion pairs
  of the ``eye_to_hand`` builder, OpenCV's scheme (and, labelled, on the ``N - 1`` consecutive
  motions, the linear-cost scheme), give ``X = T_h_e``; ``Z = T_r_c`` is the ``X`` of the inverted
  poses (``A_i^-1 Z = X B_i^-1``, as ``hecal.calibrate_hand_eye(setup="eye_to_hand")`` computes it);
* ``A_i X = Z B_i`` solvers (``hecal.batch.AXZB_METHODS``) give both at once;
* OpenCV's ``calibrateHandEye`` (all pairs, its only scheme) on the same draws, when installed.

The table gives RMS errors over the trials: rotation (deg) and translation (mm) of ``X`` and ``Z``.

    python -m experiments.closed_form_table [--trials 20] [--seed 0]
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

import hecal
from hecal import batch
from robocal import lie

N_POSES = 30
ROT_RANGE_DEG = 10.0
NOISE = dict(rot_A=1e-4, trans_A=0.05e-3, rot_B=1e-3, trans_B=0.25e-3)


def sample(trials: int, seed: int = 0):
    """``trials`` draws of the default scenario (float64 numpy arrays)."""
    keys = jax.random.split(jax.random.PRNGKey(seed), trials)
    draw = jax.jit(
        jax.vmap(
            lambda k: batch.sample_problem(
                k, N_POSES, rot_range=jnp.deg2rad(ROT_RANGE_DEG), **NOISE
            )
        )
    )
    return jax.tree_util.tree_map(np.asarray, draw(keys))


def _rms_errors(T, T_true):
    rot = np.rad2deg(np.asarray(lie.rotation_error(T, T_true)))
    tr = 1e3 * np.asarray(lie.translation_error(T, T_true))
    return float(np.sqrt(np.mean(rot**2))), float(np.sqrt(np.mean(tr**2)))


def _opencv_rows(p):
    try:
        import cv2  # noqa: F401
    except ImportError:  # optional peer
        return []
    from experiments.opencv import OPENCV_AXXB, calibrate_hand_eye

    def call(g2b, t2c, m):
        R, t = calibrate_hand_eye(g2b[:, :3, :3], g2b[:, :3, 3:], t2c[:, :3, :3], t2c[:, :3, 3:], m)
        return np.asarray(lie.make_pose(R, t.ravel()))

    rows = []
    for name in OPENCV_AXXB:
        # X: eye-in-hand reading of A X = Z B (T_target2cam = B^-1); Z: eye-to-hand (inverse A).
        X = np.stack([call(a, np.linalg.inv(b), name) for a, b in zip(p.A, p.B, strict=True)])
        Z = np.stack([call(np.linalg.inv(a), b, name) for a, b in zip(p.A, p.B, strict=True)])
        rows.append((f"opencv {name} (all pairs)", *_rms_errors(X, p.X), *_rms_errors(Z, p.Z)))
    return rows


def table(trials: int = 20, seed: int = 0) -> list[tuple]:
    """Rows ``(solver, X rot deg, X trans mm, Z rot deg, Z trans mm)``, RMS over ``trials``."""
    p = sample(trials, seed)
    problem = hecal.eye_to_hand(p.A, p.B)  # A = T_r_h, B = T_c_e; X = T_h_e, Z = T_r_c
    A, B = np.asarray(problem.A), np.asarray(problem.B)
    Ai, Bi = np.linalg.inv(A), np.linalg.inv(B)
    rows = []
    for pairs in ("all", "consecutive"):
        for m in hecal.batch.AXXB_METHODS:
            X = hecal.batch.solve_axxb(A, B, m, pairs=pairs)
            Z = hecal.batch.solve_axxb(Ai, Bi, m, pairs=pairs)
            rows.append((f"AX=XB {m} ({pairs})", *_rms_errors(X, p.X), *_rms_errors(Z, p.Z)))
    for m in hecal.batch.AXZB_METHODS:
        X, Z = hecal.batch.solve_axzb(A, B, m)
        rows.append((f"AX=ZB {m}", *_rms_errors(X, p.X), *_rms_errors(Z, p.Z)))
    return rows + _opencv_rows(p)


def format_table(rows, trials: int) -> str:
    head = (
        f"Default scenario: N = {N_POSES} poses, rotations <= {ROT_RANGE_DEG:g} deg, tracker noise "
        "0.25 mm / 1e-3 rad, robot noise 0.05 mm / 1e-4 rad; "
        f"RMS errors over {trials} trials\n"
    )
    lines = [
        head,
        f"{'solver':<30} {'X rot (deg)':>12} {'X trans (mm)':>13} {'Z rot (deg)':>12} "
        f"{'Z trans (mm)':>13}",
    ]
    for name, xr, xt, zr, zt in rows:
        lines.append(f"{name:<30} {xr:>12.4f} {xt:>13.3f} {zr:>12.4f} {zt:>13.3f}")
    lines.append(
        "(all): every one of the N(N-1)/2 motion pairs, as OpenCV uses; (consecutive): the N - 1 "
        "consecutive motions (cost linear in N). OpenCV's Tsai "
        "(>= 4.10) drops motions under 17.2 deg: with these small rotations none is left and it "
        "returns the identity (logging an error)."
    )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    print(format_table(table(args.trials, args.seed), args.trials))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
