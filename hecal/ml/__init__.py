"""hecal.ml: the noise model, losses, maximum-likelihood refinement, robust losses, the covariance
and Cramer-Rao bound, the posterior, and padding to size buckets.
"""

from robocal.lazy import getattr_of as _getattr_of

#: no names of its own: the package binds its submodules when first read
_EXPORTS = {}
__all__: list[str] = []


__getattr__ = _getattr_of(__name__, _EXPORTS, globals())
