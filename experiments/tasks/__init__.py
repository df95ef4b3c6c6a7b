"""experiments.tasks: one module a sweep kind (hand-eye, dynid, timing, planning): its trial."""

from robocal.lazy import getattr_of as _getattr_of

#: no names of its own: the package binds its submodules when first read
_EXPORTS = {}
__all__: list[str] = []


__getattr__ = _getattr_of(__name__, _EXPORTS, globals())
