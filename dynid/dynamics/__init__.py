"""dynid.dynamics: single-sample kernels, the serial-chain fast path, the batched kinematics,
dynamics and regressor, and inverse kinematics.
"""

from robocal.lazy import getattr_of as _getattr_of

#: no names of its own: the package binds its submodules when first read
_EXPORTS = {}
__all__: list[str] = []


__getattr__ = _getattr_of(__name__, _EXPORTS, globals())
