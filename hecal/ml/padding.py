"""Padding measurements to a few size buckets, so that one compiled program serves nearby sizes.

Every jitted function compiles once per input shape, about as long as a calibration takes to
run on a few CPU cores. ``hecal.calibrate`` and the convention guard therefore work on stacks
padded to :func:`bucket` ``(n)`` measurements:

* absolute poses (``A_i X = Z B_i``) with copies of the first pose at weight zero: the weighted
  closed forms (``hecal.closed_form.axzb.solve(..., weights=)``), the ML cost, its gradient and the
  information sum ``w_i r_i^T r_i`` and its derivatives, so a weight of zero removes a term;
* for the closed forms of relative motions (``A_k X = X B_k``), which take no weights, the
  identity motion, which every method's system leaves out (``R_A = R_B = I``, ``t_A = t_B = 0``
  make its rows vanish). The ML cost gets copies at weight zero instead: the derivative of the
  logarithm at the identity is not finite under automatic differentiation, and a zero weight
  times NaN is NaN;
* pair indices with ``(0, 0)``, the identity motion of any pose
  (``hecal.closed_form.axxb.solve_on_pairs``).

The padding is done in numpy: eager jax operations would each compile once per shape too.
"""

from __future__ import annotations

import numpy as np

from hecal.ml.noise import NoiseModel

__all__ = ["bucket", "pad_measurements", "pad_pairs"]


def bucket(n: int) -> int:
    """The padded number of measurements for ``n``: 256, 512, then multiples of 512.

    One bucket for every ``n <= 256`` (what a calibration records): its programs are exported
    and compiled once (``robocal.programs``), and then serve any such ``n`` in any later process.
    The zero-weight rows cost nothing that shows: a warm ``hecal.calibrate`` takes 30-50 ms
    on two cores whether 20 or 200 of its 256 rows are real.
    """
    if n > 512:
        return -(-n // 512) * 512
    return max(256, 1 << (n - 1).bit_length())


def pad_measurements(A, B, noise: NoiseModel, weights, identity: bool = False):
    """``A``, ``B`` ``(n, 4, 4)``, the noise model and the weights ``(n,)`` padded to
    :func:`bucket` ``(n)``: copies of the first measurement (``identity=False``, for absolute
    poses) or identity motions (``identity=True``, for relative motions), at weight zero;
    per-measurement noise fields padded with copies of the first. Numpy arrays out."""
    A, B, w = np.asarray(A), np.asarray(B), np.asarray(weights)
    n = A.shape[0]
    m = bucket(n) - n
    if m == 0:
        return A, B, noise, w

    def pad(x, first=None):
        x = np.asarray(x)
        fill = np.repeat(x[:1] if first is None else first[None], m, axis=0)
        return np.concatenate([x, fill.astype(x.dtype)])

    def pad_field(v, per_ndim):
        return v if v is None or np.ndim(v) != per_ndim else pad(v)

    eye = np.eye(4, dtype=A.dtype) if identity else None
    noise = NoiseModel(
        rot_A=pad_field(noise.rot_A, 1),
        trans_A=pad_field(noise.trans_A, 1),
        rot_B=pad_field(noise.rot_B, 1),
        trans_B=pad_field(noise.trans_B, 1),
        cov_A=pad_field(noise.cov_A, 3),
        cov_B=pad_field(noise.cov_B, 3),
    )
    return pad(A, eye), pad(B, eye), noise, np.concatenate([w, np.zeros(m, w.dtype)])


def pad_pairs(i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pair indices padded with ``(0, 0)`` to :func:`bucket` of their number."""
    m = bucket(len(i)) - len(i)
    z = np.zeros(m, dtype=np.asarray(i).dtype)
    return np.concatenate([i, z]), np.concatenate([j, z])
