"""hecal.closed_form: the closed-form solvers of ``A X = X B`` and ``A X = Z B`` (every classic
method, the screw-axis algorithm) and their checked, batched front
(:mod:`hecal.closed_form.solvers`).
"""

from robocal.lazy import getattr_of as _getattr_of

#: no names of its own: the package binds its submodules when first read
_EXPORTS = {}
__all__: list[str] = []


__getattr__ = _getattr_of(__name__, _EXPORTS, globals())
