"""experiments: batched Monte Carlo noise-sensitivity sweeps and the uncertainty report.

* :mod:`experiments.spec`: the sweep specification (TOML or Python), validated before anything runs;
* :mod:`experiments.engine`: jit + vmap chunks over local devices or Dask, resumable zarr results;
* :mod:`experiments.handeye`: the hand-eye trial (hecal solvers, OpenCV on the same draws, CRLB);
* :mod:`experiments.report`: the self-contained HTML uncertainty report;
* :mod:`experiments.default`: the default study (``python -m experiments default``).
"""

import os as _os

# jaxlib 0.10's batch-parallel LAPACK kernels (e.g. lapack_dtrsm_ffi -> ParallelBatchMap) block
# on the intra-op thread pool they run on; two such calls in independent branches of one program
# (here: the refinement of several starts, the bound) then wait on each other forever once the
# batch is large (seen with chunks of 100+ trials on 2 cores; a 15-line repro hangs the same way).
# Eigen's single-threaded mode makes those kernels run inline. XLA reads the flag when its CPU
# backend starts, so it is set here, before any experiment touches a device.
_FLAG = "--xla_cpu_multi_thread_eigen=false"
if _FLAG not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()

from .engine import make_plan, run  # noqa: E402
from .spec import SweepSpec, load_spec, spec_from_dict  # noqa: E402
from .store import open_results  # noqa: E402

__all__ = ["SweepSpec", "load_spec", "spec_from_dict", "run", "make_plan", "open_results"]
