"""The JAX problems of ``docs/known-issues.md``: each upstream reproducer, run after
``import hecal`` in a fresh process, must neither crash nor return a wrong sum.

On jaxlib 0.10.2 each of them fails without the XLA flag that :mod:`robocal.runtime` sets (two
segfault, one returns 267911424 for 268435456); on 0.9.2 and 0.12.1 they pass either way. A
fresh process each: a crash must not take the test runner with it, and XLA reads its flags
once, when the first backend starts.
"""

import os
import subprocess
import sys
import warnings

import pytest

REPRODUCERS = {
    # jax-ml/jax#39257: a rank-3 operand broadcast into rank 8, multiplied, one axis summed
    "39257": (
        "obs = jnp.ones((10, 4, 6), jnp.float32)\n"
        "A = jnp.ones((10, 4, 6, 9, 9, 9, 9, 9), jnp.float32)\n"
        "f = lambda o, A: jnp.log(jnp.maximum(jnp.sum(o[..., None, None, None, None, None] * A,"
        " axis=2), 1e-16))\n"
        "r = jax.jit(f)(obs, A)\n"
        "assert r.shape == (10, 4, 9, 9, 9, 9, 9) and bool(jnp.all(r == jnp.log(6.0)))\n"
    ),
    # jax-ml/jax#40412: rank-7 multiply-reduce with a size-1 axis that is not reduced
    "40412": (
        "S = (3, 1, 2, 2, 8, 8, 8)\n"
        "u = jax.random.normal(jax.random.PRNGKey(0), S, dtype=jnp.float32)\n"
        "v = jax.random.normal(jax.random.PRNGKey(1), S, dtype=jnp.float32)\n"
        "r = jax.jit(lambda a, b: jnp.sum(a * b, axis=3))(u, v)\n"
        "ref = np.sum(np.asarray(u, np.float64) * np.asarray(v, np.float64), axis=3)\n"
        "np.testing.assert_allclose(np.asarray(r), ref, rtol=1e-5, atol=1e-5)\n"
    ),
    # jax-ml/jax#39103: a vmapped 3x3 matrix-vector product then a sum: a silently wrong answer
    "39103": (
        "jax.config.update('jax_enable_x64', True)\n"
        "for dtype, n in ((jnp.float64, 16385), (jnp.float32, 32769)):\n"
        "    i = jnp.arange(n, dtype=dtype)\n"
        "    x = jnp.stack((i, jnp.zeros_like(i), jnp.zeros_like(i)), axis=1)\n"
        "    m = jnp.eye(3, dtype=dtype)\n"
        "    f = jax.jit(lambda x: jax.vmap(lambda row: jnp.sum((m @ row) ** 2))(x))\n"
        "    assert float(f(x)[-1]) == float(n - 1) ** 2, (dtype, float(f(x)[-1]))\n"
    ),
}


@pytest.mark.parametrize("issue", sorted(REPRODUCERS))
def test_upstream_reproducer_is_harmless_after_import_hecal(issue):
    code = "import hecal\nimport jax, jax.numpy as jnp, numpy as np\n" + REPRODUCERS[issue]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, f"jax-ml/jax#{issue}: rc {done.returncode}\n{done.stderr[-2000:]}"


def test_the_flag_is_set_only_where_jaxlib_needs_it_and_a_users_choice_wins():
    code = (
        "import os, hecal\n"
        "from robocal.runtime import FIRST_AFFECTED, YNN_FLAG, jaxlib_version\n"
        "flags = os.environ.get('XLA_FLAGS', '')\n"
        "if os.environ.get('CASE') == 'user':\n"
        "    assert flags == '--xla_cpu_experimental_ynn_fusion_type=-reduce', flags\n"
        "else:\n"
        "    assert (YNN_FLAG in flags.split()) == (jaxlib_version() >= FIRST_AFFECTED), flags\n"
        "    assert '--xla_force_host_platform_device_count=1' in flags\n"
    )
    for case, flags in (
        ("ours", "--xla_force_host_platform_device_count=1"),
        ("user", "--xla_cpu_experimental_ynn_fusion_type=-reduce"),
    ):
        env = dict(os.environ, JAX_PLATFORMS="cpu", CASE=case, XLA_FLAGS=flags)
        done = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300
        )
        assert done.returncode == 0, done.stderr[-2000:]


def test_condition_number_of_a_panda_sized_log_needs_no_square_workspace():
    """``jnp.linalg.svd(compute_uv=False)`` of a tall matrix allocates ``m x m`` on jaxlib
    0.9.2 to 0.12.1 (121 GB for 20,544 samples of six joints): ``dynid``'s condition number goes
    through the ``P x P`` factor of a QR instead, and equals numpy's SVD."""
    import jax.numpy as jnp
    import numpy as np

    from dynid.identification.setup import condition_number

    Phi = np.random.default_rng(0).normal(size=(20544, 6, 60)) * np.logspace(0, 3, 60)
    s = np.linalg.svd(Phi.reshape(-1, 60), compute_uv=False)
    np.testing.assert_allclose(condition_number(jnp.asarray(Phi)), s[0] / s[-1], rtol=1e-10)


def _declared(name: str):
    import tomllib

    from packaging.requirements import Requirement

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    with open(os.path.join(root, "pyproject.toml"), "rb") as f:
        deps = tomllib.load(f)["project"]["dependencies"]
    return next(Requirement(d).specifier for d in deps if Requirement(d).name == name)


def test_declared_range_leaves_out_the_jaxlib_whose_batched_lapack_deadlocks():
    from robocal.runtime import DEADLOCKING

    lo, hi = (".".join(map(str, v)) for v in DEADLOCKING)
    for name in ("jax", "jaxlib"):
        spec = _declared(name)
        for v in ("0.10.0", "0.10.1", "0.10.2", "0.11.0"):
            assert v not in spec, (name, v, str(spec))
        for v in ("0.9.2", "0.11.1", "0.11.2", "0.12.1"):
            assert v in spec, (name, v, str(spec))
    assert (lo, hi) == ("0.10.0", "0.11.1")


def test_the_deadlock_warning_names_the_fix_and_only_for_those_releases():
    from robocal.runtime import JaxlibDeadlockWarning, warn_deadlocking_jaxlib

    for v in ((0, 10, 0), (0, 10, 2), (0, 11, 0)):
        with pytest.warns(JaxlibDeadlockWarning, match=r"deadlock.*0\.9\.2.*Python >= 3\.12"):
            assert warn_deadlocking_jaxlib(v, once=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for v in ((0, 9, 2), (0, 11, 1), (0, 12, 1), ()):
            assert not warn_deadlocking_jaxlib(v, once=False)


def test_installed_jaxlib_fans_out_its_lapack_batches_only_if_we_warn():
    """The mechanism, read from the installed binary: the LAPACK kernels of jaxlib 0.10.0-0.11.0
    call ``jax::ParallelBatchMap`` (0.9.2, 0.11.1 and later loop over the batch inline). Fails
    if a release
    we accept brings the fan-out back, or if our range names releases that lack it."""
    import glob

    import jaxlib

    from robocal.runtime import jaxlib_version, warn_deadlocking_jaxlib

    (lib,) = glob.glob(os.path.join(os.path.dirname(jaxlib.__file__), "cpu", "_lapack*.so"))
    with open(lib, "rb") as f:
        fans_out = b"ParallelBatchMap" in f.read()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert fans_out == warn_deadlocking_jaxlib(jaxlib_version(), once=False), lib
