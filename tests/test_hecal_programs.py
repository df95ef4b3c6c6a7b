"""``hecal.programs``: exported programs, reloaded without tracing, compute what ``jax.jit`` does.

A new ``persistent_jit`` wrapper of the same function stands for a new process: it holds no
program in memory, so it must read the one on disk (and the function's trace counter shows
whether it traced). The command-line test runs real new processes, where the loaded programs
call LAPACK kernels that no lowering has registered (the case that crashed before
``hecal.programs`` registered them itself).
"""

import json
import os
import subprocess
import sys
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hecal
from hecal import synthetic
from hecal.io import write_pose_csv
from hecal.programs import persistent_jit, program_folder, use_program_cache

TRACES = {"n": 0}


class Pair(NamedTuple):
    first: jax.Array
    second: jax.Array | None


def _fun(A, noise, w, scale):
    """A pytree argument (a NoiseModel), a static one, LAPACK inside, nested outputs."""
    TRACES["n"] += 1
    S = A @ jnp.swapaxes(A, -1, -2) + noise.rot_A * jnp.eye(A.shape[-1], dtype=A.dtype)
    L = jnp.linalg.cholesky(S)
    lam = jnp.linalg.eigvalsh(S)
    return Pair(jnp.sum(w * lam[..., 0]) * scale, None), {"L": L, "lam": [lam, noise.trans_A]}


@pytest.fixture
def folder(tmp_path):
    before = program_folder()
    use_program_cache(tmp_path / "programs")
    yield tmp_path / "programs"
    use_program_cache(before)


def _args(n=5, seed=0):
    rng = np.random.default_rng(seed)
    A = jnp.asarray(rng.normal(size=(n, 3, 3)))
    noise = hecal.NoiseModel(rot_A=0.03, trans_A=0.01, rot_B=0.0, trans_B=0.0)
    return A, noise, jnp.asarray(rng.uniform(size=n))


def _assert_same(out, ref):
    for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(ref), strict=True):
        # the same StableHLO compiled by the same XLA: equal to the last bit
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_program_is_exported_once_and_reloaded_without_tracing(folder):
    A, noise, w = _args()
    ref = jax.jit(_fun, static_argnames="scale")(A, noise, w, scale=2.0)
    first = persistent_jit(_fun, static_argnames="scale")
    out = first(A, noise, w, scale=2.0)
    _assert_same(out, ref)
    assert type(out[0]) is Pair and out[0].second is None and set(out[1]) == {"L", "lam"}
    assert len(list(folder.glob("*.jaxprog"))) == 1

    traced = TRACES["n"]
    again = persistent_jit(_fun, static_argnames="scale")  # a new process: nothing in memory
    _assert_same(again(A, noise, w, scale=2.0), ref)
    assert TRACES["n"] == traced, "the program on disk was traced again"
    assert len(list(folder.glob("*.jaxprog"))) == 1

    # another shape, another static value: programs of their own, never a wrong one
    A7, noise7, w7 = _args(7, seed=1)
    _assert_same(again(A7, noise7, w7, scale=2.0), jax.jit(_fun, static_argnames="scale")(
        A7, noise7, w7, scale=2.0
    ))  # fmt: skip
    _assert_same(again(A, noise, w, scale=3.0), jax.jit(_fun, static_argnames="scale")(
        A, noise, w, scale=3.0
    ))  # fmt: skip
    assert len(list(folder.glob("*.jaxprog"))) == 3


def test_under_tracing_it_is_the_jitted_function(folder):
    """grad and vmap see the ordinary jitted function: differentiable, batchable, no file."""
    A, noise, w = _args()
    f = persistent_jit(_fun, static_argnames="scale")

    def loss(fun, A):
        return fun(A, noise, w, scale=2.0)[0].first

    g = jax.grad(lambda A: loss(f, A))(A)
    g_ref = jax.grad(lambda A: loss(jax.jit(_fun, static_argnames="scale"), A))(A)
    np.testing.assert_allclose(g, g_ref, rtol=1e-12)
    batched = jax.vmap(lambda A: loss(f, A))(jnp.stack([A, 2 * A]))
    assert batched.shape == (2,)
    assert not list(folder.glob("*.jaxprog"))


def test_an_unreadable_program_is_exported_again(folder):
    A, noise, w = _args()
    ref = persistent_jit(_fun, static_argnames="scale")(A, noise, w, scale=2.0)
    (path,) = folder.glob("*.jaxprog")
    path.write_bytes(path.read_bytes()[:100])  # truncated, as by a full disk
    out = persistent_jit(_fun, static_argnames="scale")(A, noise, w, scale=2.0)
    _assert_same(out, ref)
    assert path.stat().st_size > 100


def test_with_the_cache_off_nothing_is_written(tmp_path):
    before = program_folder()
    use_program_cache(None)
    try:
        A, noise, w = _args()
        _assert_same(
            persistent_jit(_fun, static_argnames="scale")(A, noise, w, scale=2.0),
            jax.jit(_fun, static_argnames="scale")(A, noise, w, scale=2.0),
        )
    finally:
        use_program_cache(before)
    assert not list(tmp_path.iterdir())


def test_a_registered_class_among_the_outputs_is_refused_with_the_fix(folder):
    """An equinox Module's node data does not survive pickling: refused at export, not
    corrupted on load."""

    def module_out(x):
        return hecal.NoiseModel(rot_A=x, trans_A=x)

    with pytest.raises(TypeError, match="return tuples, lists, dicts or named tuples"):
        persistent_jit(module_out)(jnp.ones(()))


NOISE = dict(rot_A=5e-4, trans_A=5e-4, rot_B=1e-3, trans_B=3e-4)


def test_the_command_line_reuses_its_programs_in_a_new_process(tmp_path):
    """Two ``hecal calibrate`` processes with one cache folder: the second, at another number
    of poses of the same size bucket, loads every program (no file written or rewritten) and
    gives the estimate ``hecal.calibrate`` gives in this process, without the caches."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", ROBOCAL_JAX_CACHE=str(tmp_path / "cache"))
    args = ["--noise-rot-A", "5e-4", "--noise-trans-A", "5e-4",
            "--noise-rot-B", "1e-3", "--noise-trans-B", "3e-4"]  # fmt: skip
    poses = {}
    for n in (20, 45):
        p = synthetic.sample_problem(jax.random.PRNGKey(n), n, **NOISE)
        A, B = np.asarray(p.A), np.asarray(p.B)
        write_pose_csv(tmp_path / f"robot{n}.csv", np.arange(n) * 0.5, A)
        write_pose_csv(tmp_path / f"tracker{n}.csv", np.arange(n) * 0.5, B)
        poses[n] = (A, B)

    def run(n):
        cmd = [sys.executable, "-m", "hecal", "calibrate", "--setup", "eye_to_hand",
               "--robot", str(tmp_path / f"robot{n}.csv"),
               "--tracker", str(tmp_path / f"tracker{n}.csv"), *args,
               "--out", str(tmp_path / f"r{n}.json"), "--quiet"]  # fmt: skip
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
        assert done.returncode == 0, done.stderr[-3000:]
        return json.loads((tmp_path / f"r{n}.json").read_text())

    run(20)
    programs = tmp_path / "cache" / "programs"
    files = {f: f.stat().st_mtime_ns for f in programs.glob("*.jaxprog")}
    assert len(files) >= 4  # guard, closed form, solve, Laplace step
    result = run(45)
    assert {f: f.stat().st_mtime_ns for f in programs.glob("*.jaxprog")} == files

    A, B = poses[45]
    est = hecal.calibrate(hecal.eye_to_hand(A, B, noise=hecal.NoiseModel(**NOISE)))
    for name, T in (("X", est.X), ("Z", est.Z)):
        np.testing.assert_allclose(result["transforms"][name]["matrix"], T, rtol=0, atol=1e-12)
    sd = np.sqrt(np.diag(np.asarray(est.covariance)))
    np.testing.assert_allclose(
        result["transforms"]["X"]["std_translation_mm"], 1e3 * sd[:3], rtol=1e-9
    )
