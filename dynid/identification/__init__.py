"""dynid.identification: the setup and regressor, cutoff and friction selection, the overfitting
verdict, the gray-box residual, the identification pipeline and its result, physically consistent
fits, quasi-static identification and the posterior.
"""

from robocal.lazy import getattr_of as _getattr_of

#: no names of its own: the package binds its submodules when first read
_EXPORTS = {}
__all__: list[str] = []


__getattr__ = _getattr_of(__name__, _EXPORTS, globals())
