"""experiments: batched Monte Carlo noise-sensitivity sweeps and the uncertainty report.

* :mod:`experiments.spec`: the sweep specification (TOML or Python), validated before anything runs;
* :mod:`experiments.engine`: jit + vmap chunks over local devices or Dask, resumable zarr results;
* :mod:`experiments.handeye`: the hand-eye trial (hecal solvers, OpenCV on the same draws, CRLB);
* :mod:`experiments.dynid_task`: the dynid trial (simulated TX90 controller log, preprocessing,
  weighted least squares) of a ``kind = "dynid"`` impairment sweep;
* :mod:`experiments.report`: the self-contained HTML uncertainty report;
* :mod:`experiments.default`: the default study (``python -m experiments default``).
"""

from .engine import make_plan, run
from .spec import SweepSpec, load_spec, spec_from_dict
from .store import open_results

__all__ = ["SweepSpec", "load_spec", "spec_from_dict", "run", "make_plan", "open_results"]
