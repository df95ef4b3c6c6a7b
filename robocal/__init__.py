"""robocal: the floor under hecal and dynid.

What both packages need and neither owns: XLA settings for entry points (:mod:`robocal.runtime`),
the compilation caches (:mod:`robocal.cache`, :mod:`robocal.programs`), lazy package faces
(:mod:`robocal.lazy`), the SO(3)/SE(3) and quaternion kernels (:mod:`robocal.lie`,
:mod:`robocal.se3`, :mod:`robocal.quat`), normal equations and least squares
(:mod:`robocal.lsq`, :mod:`robocal.hac`) and the MCMC driver (:mod:`robocal.mcmc`). It imports
neither hecal nor dynid. Importing it sets the XLA flag of :mod:`robocal.runtime` (said there),
and warns when the installed jaxlib is one that can deadlock.
"""

from robocal.runtime import configure_xla as _configure_xla
from robocal.runtime import warn_deadlocking_jaxlib as _warn_deadlocking_jaxlib

# before anything imports jax's backend: an XLA flag that this jaxlib's results need
_configure_xla()
# a jaxlib outside the declared range whose batched linear algebra can hang: said at import
_warn_deadlocking_jaxlib()

from robocal.lazy import getattr_of as _getattr_of  # noqa: E402

#: no names of its own: the package binds its submodules when first read
_EXPORTS = {}
__all__: list[str] = []


__getattr__ = _getattr_of(__name__, _EXPORTS, globals())
