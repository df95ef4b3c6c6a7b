"""The test suite's shortcut to ``hecal.calibrate`` on arrays already in the estimators' form."""

import hecal


def refine(A, B, X0=None, Z0=None, noise=None, absolute=None, **kw):
    """``hecal.calibrate`` of ``A X = Z B`` (absolute poses, ``Z0`` given or ``absolute=True``)
    or ``A X = X B`` (motions), started at ``(X0, Z0)`` when given (closed form otherwise)."""
    absolute = (Z0 is not None) if absolute is None else absolute
    build = hecal.eye_to_hand if absolute else hecal.from_motions  # eye_to_hand: A, B unchanged
    problem = build(A, B, noise=noise)
    start = None if X0 is None else (X0, Z0)
    return hecal.calibrate(problem, start=start, **kw)


def arrays(problem):
    """``(A, B)`` of a problem as numpy arrays (what the array-level solvers take)."""
    import numpy as np

    return np.asarray(problem.A), np.asarray(problem.B)
