"""Tests run in float64 on the CPU; shared fixtures and the recorded data's folder.

The Panda model comes from the installed ``example-robot-data`` (the ``test`` extra):
:func:`dynid.models.panda`, so tests that need only the robot, not a recorded log, run without
the data folder; without the package they skip, or fail in CI, as for missing data.

Recorded data is read from ``../shared/data`` when present, else from the cache that
``python -m experiments.data fetch`` fills (``$ROBOCAL_DATA``, default ``~/.cache/robocal/data``;
:func:`experiments.data.root`). A test that needs it and finds none skips with the reason, or
fails when ``ROBOCAL_REQUIRE_DATA=1`` (set by ``.ci/run``): in CI missing data is an error.
"""

import os
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# The command line's caches of compiled programs (on by default) stay off in tests that call it
# in this process: a test must not write to the user's home; tests/hecal/test_hecal_programs.py
# checks the caches in a folder of its own.
os.environ["ROBOCAL_JAX_CACHE"] = "off"

import jax  # noqa: E402
import pytest  # noqa: E402

from robocal.runtime import configure_xla  # noqa: E402

configure_xla()  # the XLA flag hecal needs, before any backend starts (importing jax starts none)
jax.config.update("jax_enable_x64", True)


def _memory_maps() -> tuple[int, int] | None:
    """``(mappings of this process, the kernel's limit vm.max_map_count)``, or ``None`` where
    ``/proc`` does not tell (not Linux)."""
    try:
        with open("/proc/self/maps", "rb") as f:
            n = sum(1 for _ in f)
        with open("/proc/sys/vm/max_map_count") as f:
            return n, int(f.read())
    except (OSError, ValueError):
        return None


@pytest.fixture(autouse=True)
def _release_compiled_programs():
    """Drop JAX's compiled programs when this worker nears the kernel's limit on memory maps.

    Each program XLA:CPU compiles keeps about nine memory mappings until it is freed; a test
    worker compiles thousands, and at ``vm.max_map_count`` (65,530 by default) the next
    compilation's allocation fails and the process aborts inside ``backend_compile_and_load``
    (``docs/known-issues.md``). Past 60 % of the limit the caches are cleared, so later tests
    compile what they need again.
    """
    yield
    maps = _memory_maps()
    if maps is not None and maps[0] > 0.6 * maps[1]:
        import gc

        jax.clear_caches()
        gc.collect()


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


@pytest.fixture(scope="session")
def panda_urdf() -> str:
    """The Panda's URDF without the hand (:func:`dynid.models.panda_urdf`); skips, or fails in
    CI, when example-robot-data is not installed."""
    import dynid

    try:
        return dynid.models.panda_urdf()
    except ImportError as e:
        missing_data(str(e))


@pytest.fixture(scope="session")
def ur5_urdf_path() -> Path:
    """``ur_description/urdf/ur5_robot.urdf`` of the installed example-robot-data: a URDF written
    by others (meshes, a ``world`` link, fixed frames after the flange), for the reader's tests.
    Skips, or fails in CI, when the package is not installed."""
    from importlib import metadata

    member = "ur_description/urdf/ur5_robot.urdf"
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        missing_data("example-robot-data is not installed (pip install robocal[test])")
    hits = [f for f in dist.files or () if str(f).endswith(member)]
    if len(hits) != 1:
        missing_data(f"example-robot-data {dist.version} holds {len(hits)} files {member}")
    return Path(dist.locate_file(hits[0]))


@pytest.fixture(scope="session")
def panda_robot(panda_urdf):
    """:func:`dynid.models.panda` (skips like :func:`panda_urdf` without its package)."""
    import dynid

    return dynid.models.panda()
