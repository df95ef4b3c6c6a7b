"""The uncertainty of a calibration from the ``hecal.Problem`` it is built on: the Cramer-Rao
bound (:func:`crlb`) and the posterior (:func:`posterior`).

These are the user's stage. Each takes a Problem (its poses, the noise propagated to them, its
time model) or the bare arrays, and hands arrays to the kernels :func:`hecal.ml.bound.crlb` and
:func:`hecal.ml.bayes.posterior`, which know nothing of a Problem; their docstrings give the
math.
"""

from __future__ import annotations

from jaxtyping import Array, Float

from hecal.ml import bayes, bound
from hecal.ml.noise import NoiseModel
from hecal.problem import Problem

__all__ = ["crlb", "posterior"]


def crlb(A, B=None, X=None, Z=None, noise: NoiseModel | None = None) -> Float[Array, "p p"]:
    """Cramer-Rao bound on the tangent perturbation of X (6x6) or (X, Z) (12x12).

    ``crlb(problem, X, Z)`` takes a ``hecal.Problem`` (its ``A``, ``B`` and propagated noise:
    build it from the true poses for the bound of a simulated design), or the arrays as below.

    ``A``, ``B``: the true (noise-free) poses, shape ``(N, 4, 4)``; motion pairs when ``Z`` is
    None (``A_k X = X B_k``), absolute poses otherwise (``A_k X = Z B_k``). ``noise``: the
    ``NoiseModel`` of the measurements; it must be specified (not all zero).

    Returns the bound in the layout of ``Estimate.covariance``, with ``+inf`` along directions the
    data do not determine (see :mod:`hecal.ml.bound`); use ``hecal.batch.crlb_arrays`` for rank
    and null space.

    A problem with a time model (``hecal.from_streams(..., time_model=...)``, built from the true
    streams at the true offset and drift: its ``timing.start``) gives the bound of the joint
    estimate in the layout of ``Estimate.joint_covariance``: ``(X, Z, time_offset [s],
    clock_drift)``, 13x13 or 14x14.
    """
    if not isinstance(A, Problem):
        return bound.crlb(A, B, X, Z, noise)
    problem, X, Z = A, B, X
    timing = problem.timing if problem.timing is not None and problem.timing.n_params else None
    noise = problem.noise if noise is None else noise
    return bound.crlb(problem.A, problem.B, X, Z, noise, timing=timing, setup=problem.setup)


def posterior(estimate, A, B=None, noise=None, **options) -> bayes.Posterior:
    """Sample the posterior of X (and Z) around ``estimate`` (the output of ``hecal.calibrate``).

    ``posterior(estimate, problem)`` with the ``hecal.Problem`` it was calibrated on, or
    ``posterior(estimate, A, B, noise)`` with the arrays (without ``estimate.Z`` the model is
    ``A_k X = X B_k`` on motion pairs, with it ``A_k X = Z B_k`` on absolute poses).
    ``options``: those of :func:`hecal.ml.bayes.posterior` (``n_samples``, ``seed``,
    ``n_walkers``, ``sample_noise_scale``, ``burn``, ``progress``, ``moves``), whose module
    docstring gives the model, the prior and the sampler.
    """
    if isinstance(A, Problem):  # its poses and noise
        A, B, noise = A.A, A.B, (A.noise if noise is None else noise)
    return bayes.posterior(estimate, A, B, noise, **options)
