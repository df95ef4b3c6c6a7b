"""Tests run in float64 on the CPU; shared fixtures and the recorded data's folder.

Recorded data is read from ``../shared/data`` when present, else from the cache that
``python -m experiments.data fetch`` fills (``$ROBOCAL_DATA``, default ``~/.cache/robocal/data``;
:func:`experiments.data.root`). A test that needs it and finds none skips with the reason, or
fails when ``ROBOCAL_REQUIRE_DATA=1`` (set by ``.ci/run``): in CI missing data is an error.
"""

import os
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# The command line's caches of compiled programs (on by default) stay off in tests that call it
# in this process: a test must not write to the user's home; tests/test_hecal_programs.py
# checks the caches in a folder of its own.
os.environ["ROBOCAL_JAX_CACHE"] = "off"

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def missing_data(reason: str):
    """Skip the running test with ``reason``, or fail it when the data is required (CI)."""
    from experiments.data import REQUIRE_ENV, required

    if required():
        pytest.fail(f"{reason} ({REQUIRE_ENV} is set: missing data is an error)", pytrace=False)
    pytest.skip(reason)


class DataPath(type(Path())):
    """A path under the data folder whose ``/`` checks that the result exists: a file the
    folder lacks (e.g. ``robots/*.urdf``, which the fetched cache does not hold) skips the test,
    or fails it under ``ROBOCAL_REQUIRE_DATA=1``, instead of raising FileNotFoundError."""

    def __truediv__(self, key):
        p = super().__truediv__(key)
        if not p.exists():
            missing_data(f"{p} is not in the data folder")
        return p


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The recorded data's folder (see the module docstring); skips, or fails in CI, if absent."""
    from experiments.data import cache_dir, root

    r = root()
    if r is None:
        missing_data(
            f"real data folder {SHARED_DATA} is absent and the cache {cache_dir()} is not "
            "filled (run `python -m experiments.data fetch`)"
        )
    return DataPath(r)
