"""hecal.cli: the ``hecal`` command line (:mod:`hecal.cli.commands`; ``hecal plan``:
:mod:`hecal.cli.plan`).
"""

from robocal.lazy import getattr_of as _getattr_of

#: no names of its own: the package binds its submodules when first read
_EXPORTS = {}
__all__: list[str] = []


__getattr__ = _getattr_of(__name__, _EXPORTS, globals())
