"""experiments: batched Monte Carlo noise-sensitivity sweeps and the uncertainty report.

* :mod:`experiments.spec`: the sweep specification (TOML or Python), validated before anything runs;
* :mod:`experiments.engine`: jit + vmap chunks over local devices or Dask, resumable zarr results;
* :mod:`experiments.tasks.handeye`: the hand-eye trial (hecal solvers, OpenCV on the same draws,
  CRLB);
* :mod:`experiments.tasks.dynid`: the dynid trial (simulated TX90 controller log, preprocessing,
  weighted least squares) of a ``kind = "dynid"`` impairment sweep;
* :mod:`experiments.report`: the self-contained HTML uncertainty report;
* :mod:`experiments.default`: the default study (``python -m experiments default``).
"""

from typing import TYPE_CHECKING

# hecal first: it sets the XLA flag this jaxlib's results need before jax starts a backend
from robocal.lazy import getattr_of as _getattr_of

#: each public name and the module that defines it (imported when first read: robocal.lazy)
_EXPORTS = {
    "SweepSpec": ".spec",
    "load_spec": ".spec",
    "spec_from_dict": ".spec",
    "run": ".engine",
    "make_plan": ".engine",
    "open_results": ".store",
}

if TYPE_CHECKING:
    from experiments.engine import make_plan, run
    from experiments.spec import load_spec, spec_from_dict, SweepSpec
    from experiments.store import open_results

__all__ = list(_EXPORTS)


__getattr__ = _getattr_of(__name__, _EXPORTS, globals())


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
