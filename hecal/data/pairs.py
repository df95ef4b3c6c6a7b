"""The pair schemes of relative motions ``(A_i^-1 A_j, B_i^-1 B_j)`` built from absolute poses."""

from __future__ import annotations

import numpy as np

__all__ = ["PAIR_SCHEMES", "pair_indices"]

#: pair schemes of motions built from absolute poses
PAIR_SCHEMES: tuple[str, ...] = ("consecutive", "all", "star")


def pair_indices(n: int, pairs: str) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(i, j)`` of the motions ``A_i^-1 A_j`` of a pair scheme over ``n`` poses.

    ``"consecutive"``: ``(k, k + 1)``, ``n - 1`` pairs, cost linear in ``n``; ``"star"``:
    ``(0, k)``; ``"all"``: every ``i < j`` in row-major order (``n (n - 1) / 2`` pairs, OpenCV's
    scheme).
    """
    if pairs == "consecutive":
        i = np.arange(n - 1)
        return i, i + 1
    if pairs == "star":
        j = np.arange(1, n)
        return np.zeros_like(j), j
    if pairs == "all":
        return np.triu_indices(n, k=1)
    raise ValueError(f"unknown pair scheme {pairs!r}; expected one of {', '.join(PAIR_SCHEMES)}.")
