"""``robocal.programs``: exported programs, reloaded without tracing, compute what ``jax.jit`` does.

A new ``persistent_jit`` wrapper of the same function stands for a new process: it holds no
program in memory, so it must read the one on disk (and the function's trace counter shows
whether it traced). The command-line test runs real new processes, where the loaded programs
call LAPACK kernels that no lowering has registered (the case that crashed before
``robocal.programs`` registered them itself).
"""

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hecal
from hecal.data import synthetic
from hecal.data.io import write_pose_csv
from robocal.programs import persistent_jit, program_folder, use_program_cache

TRACES = {"n": 0}


class Pair(NamedTuple):
    first: jax.Array
    second: jax.Array | None


# jax.export keeps a named tuple among the outputs when its class is registered by name
jax.export.register_namedtuple_serialization(Pair, serialized_name="tests.test_hecal_programs.Pair")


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


def _assert_runs_as_jitted():
    A, noise, w = _args()
    _assert_same(
        persistent_jit(_fun, static_argnames="scale")(A, noise, w, scale=2.0),
        jax.jit(_fun, static_argnames="scale")(A, noise, w, scale=2.0),
    )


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
    assert len(list(folder.glob("*.hlo"))) == 1

    traced = TRACES["n"]
    again = persistent_jit(_fun, static_argnames="scale")  # a new process: nothing in memory
    _assert_same(again(A, noise, w, scale=2.0), ref)
    assert TRACES["n"] == traced, "the program on disk was traced again"
    assert len(list(folder.glob("*.hlo"))) == 1

    # another shape, another static value: programs of their own, never a wrong one
    A7, noise7, w7 = _args(7, seed=1)
    _assert_same(again(A7, noise7, w7, scale=2.0), jax.jit(_fun, static_argnames="scale")(
        A7, noise7, w7, scale=2.0
    ))  # fmt: skip
    _assert_same(again(A, noise, w, scale=3.0), jax.jit(_fun, static_argnames="scale")(
        A, noise, w, scale=3.0
    ))  # fmt: skip
    assert len(list(folder.glob("*.hlo"))) == 3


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
    assert not list(folder.glob("*.hlo"))


def test_an_unreadable_program_is_exported_again(folder):
    A, noise, w = _args()
    ref = persistent_jit(_fun, static_argnames="scale")(A, noise, w, scale=2.0)
    (path,) = folder.glob("*.hlo")
    size = path.stat().st_size
    path.write_bytes(path.read_bytes()[:100])  # truncated, as by a full disk
    out = persistent_jit(_fun, static_argnames="scale")(A, noise, w, scale=2.0)
    _assert_same(out, ref)
    assert path.stat().st_size == size  # replaced by a whole one

    flipped = bytearray(path.read_bytes())  # the same length, one byte changed: the hash
    flipped[size // 2] ^= 0xFF
    path.write_bytes(bytes(flipped))
    _assert_same(persistent_jit(_fun, static_argnames="scale")(A, noise, w, scale=2.0), ref)
    assert path.read_bytes() != bytes(flipped)


def test_a_valid_program_under_another_key_is_replaced_not_used(folder):
    """Program files renamed onto another signature's key: the index names another signature,
    so the call traces, gives its own answer, and writes its own program in their place."""
    A, noise, w = _args()
    A7, noise7, w7 = _args(7, seed=1)
    persistent_jit(_fun, static_argnames="scale")(A, noise, w, scale=2.0)
    persistent_jit(_fun, static_argnames="scale")(A7, noise7, w7, scale=2.0)
    (k5, k7) = sorted(folder.glob("*.hlo"), key=lambda f: f.stat().st_mtime_ns)
    for suffix in (".hlo", ".json"):  # the N = 5 program now under the N = 7 key
        k7.with_suffix(suffix).write_bytes(k5.with_suffix(suffix).read_bytes())
    ref7 = jax.jit(_fun, static_argnames="scale")(A7, noise7, w7, scale=2.0)
    _assert_same(persistent_jit(_fun, static_argnames="scale")(A7, noise7, w7, scale=2.0), ref7)
    assert k7.read_bytes() != k5.read_bytes()


def test_a_planted_pickle_is_never_executed(folder, tmp_path):
    """The cache deserialises no code: pickles that would run a command, planted under every
    name the cache uses, are ignored (exported over), and the answer is right."""
    import pickle

    marker = tmp_path / "planted-code-ran"

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    A, noise, w = _args()
    ref = jax.jit(_fun, static_argnames="scale")(A, noise, w, scale=2.0)
    persistent_jit(_fun, static_argnames="scale")(A, noise, w, scale=2.0)
    (hlo,) = folder.glob("*.hlo")
    planted = pickle.dumps(Payload())
    for f in (hlo, hlo.with_suffix(".json"), hlo.with_suffix(".jaxprog")):
        f.write_bytes(planted)
    _assert_same(persistent_jit(_fun, static_argnames="scale")(A, noise, w, scale=2.0), ref)
    assert not marker.exists()
    json.loads(hlo.with_suffix(".json").read_text())  # exported again: a plain-data index


@pytest.mark.parametrize("case", ["file", "others_can_write", "another_owner", "unwritable"])
def test_an_unsafe_or_unusable_folder_is_refused_in_one_line(tmp_path, case):
    """A folder others could write (a program is code the process runs), a path that is a file
    or cannot be created: one CacheFolderWarning naming the problem, then no cache at all."""
    from robocal.programs import CacheFolderWarning

    path = tmp_path / "cache"
    words = {
        "file": "is a file",
        "others_can_write": "writable by others",
        "another_owner": "owned by user id",
        "unwritable": "cannot be created",
    }[case]
    if case == "file":
        path.write_text("not a folder")
    elif case == "others_can_write":
        path.mkdir()
        path.chmod(0o777)
    elif case == "another_owner":
        if os.getuid() != 0:
            pytest.skip("only root can give a folder to another user")
        path.mkdir(mode=0o700)
        os.chown(path, 12345, 12345)
    else:
        if os.getuid() == 0:
            path = Path("/proc/robocal-cache")  # not creatable even by root
        else:
            tmp_path.chmod(0o500)
    before = program_folder()
    try:
        with pytest.warns(CacheFolderWarning, match=words) as seen:
            assert use_program_cache(path) is None
        assert len(seen) == 1 and "\n" not in str(seen[0].message)
        _assert_runs_as_jitted()
    finally:
        use_program_cache(before)
        tmp_path.chmod(0o700)


def test_with_the_cache_off_nothing_is_written(tmp_path):
    before = program_folder()
    use_program_cache(None)
    try:
        _assert_runs_as_jitted()
    finally:
        use_program_cache(before)
    assert not list(tmp_path.iterdir())


def test_a_program_that_cannot_be_exported_runs_as_jitted(folder):
    """An output jax.export cannot serialise (an equinox Module): a cache miss, not an error;
    the answer is the jitted one and nothing is written."""

    def module_out(x):
        return hecal.NoiseModel(rot_A=x, trans_A=2 * x)

    out = persistent_jit(module_out)(jnp.ones(()))
    assert isinstance(out, hecal.NoiseModel) and float(out.trans_A) == 2.0
    assert not list(folder.glob("*.hlo"))


def test_an_unreadable_compilation_cache_entry_is_repaired(tmp_path):
    """JAX never overwrites an entry it cannot read; ``use_compilation_cache`` removes it at the
    next miss, so the fresh compilation is written in its place (three new processes)."""
    code = (
        "import sys, jax, jax.numpy as jnp\n"
        "from robocal.cache import use_compilation_cache\n"
        "use_compilation_cache(sys.argv[1], quiet=True, programs=False)\n"
        "print(float(jax.jit(lambda x: jnp.linalg.norm(jnp.sin(x) @ x.T))(jnp.ones((3, 3)))))\n"
    )
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)

    def run():
        done = subprocess.run([sys.executable, "-c", code, str(tmp_path / "c")], env=env,
                              capture_output=True, text=True, timeout=300)  # fmt: skip
        assert done.returncode == 0, done.stderr[-2000:]
        return done

    first = run()
    entries = {f: f.read_bytes() for f in (tmp_path / "c").glob("*-cache")}
    assert entries
    for f, data in entries.items():
        f.write_bytes(data[: len(data) // 3])  # cut short, as by a kill mid-write
    second = run()
    assert second.stdout == first.stdout
    assert "Error reading persistent compilation cache" not in second.stderr  # quiet
    # written anew (the bytes hold the compile time, so they differ), and read at the next run
    repaired = {f: f.read_bytes() for f in (tmp_path / "c").glob("*-cache")}
    assert set(repaired) == set(entries)
    assert all(len(repaired[f]) > len(entries[f]) // 3 for f in entries)
    assert run().stdout == first.stdout
    assert {f: f.read_bytes() for f in (tmp_path / "c").glob("*-cache")} == repaired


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
    files = {f: f.stat().st_mtime_ns for f in programs.glob("*.hlo")}
    assert len(files) >= 4  # guard, closed form, solve, Laplace step
    result = run(45)
    assert {f: f.stat().st_mtime_ns for f in programs.glob("*.hlo")} == files

    A, B = poses[45]
    est = hecal.calibrate(hecal.eye_to_hand(A, B, noise=hecal.NoiseModel(**NOISE)))
    for name, T in (("X", est.X), ("Z", est.Z)):
        np.testing.assert_allclose(result["transforms"][name]["matrix"], T, rtol=0, atol=1e-12)
    sd = np.sqrt(np.diag(np.asarray(est.covariance)))
    np.testing.assert_allclose(
        result["transforms"]["X"]["std_translation_mm"], 1e3 * sd[:3], rtol=1e-9
    )
