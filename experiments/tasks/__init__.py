"""experiments.tasks: one module a sweep kind (hand-eye, dynid, timing, planning): its trial."""

from robocal.lazy import attribute as _attribute

#: no names of its own: the package binds its submodules when first read
_EXPORTS = {}
__all__: list[str] = []


def __getattr__(name: str):
    # submodules are imported when first read, as an eagerly imported package would bind them
    return _attribute(__name__, _EXPORTS, globals(), name)
