"""The command lines start without jax: ``--help`` and ``--version`` answer at once, and the
package faces (``import hecal``, ``dynid``, ``experiments``) import their kernels only when a
name is first used (``robocal.lazy``)."""

import os
import subprocess
import sys

import pytest

PROBE = (
    "import runpy, sys\n"
    "sys.argv = [{prog!r}, {flag!r}]\n"
    "try:\n"
    "    runpy.run_module({module!r}, run_name='__main__')\n"
    "except SystemExit as e:\n"
    "    assert e.code in (0, None), e.code\n"
    "assert 'jax' not in sys.modules, 'jax was imported'\n"
)


def _python(code: str) -> subprocess.CompletedProcess:
    """``code`` run by a fresh Python; it must exit 0."""
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=300,
        env=dict(os.environ, JAX_PLATFORMS="cpu"),
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return done


@pytest.mark.parametrize("module", ["hecal", "dynid", "experiments"])
@pytest.mark.parametrize("flag", ["--help", "--version"])
def test_help_and_version_do_not_import_jax(module, flag):
    done = _python(PROBE.format(prog=module, flag=flag, module=module))
    assert ("usage:" in done.stdout) if flag == "--help" else ("0." in done.stdout)


def test_the_faces_are_lazy_and_complete():
    code = (
        "import sys, robocal, hecal, dynid, experiments\n"
        "assert 'jax' not in sys.modules\n"
        "for pkg in (hecal, dynid, experiments):\n"
        "    for name in pkg.__all__:\n"
        "        assert getattr(pkg, name) is not None, (pkg.__name__, name)\n"
        "assert robocal.lie.__name__ == 'robocal.lie' and hecal.calibrate.__module__ == "
        "'hecal.calibration'\n"
        "# a submodule outside the face is still reached by its name\n"
        "assert dynid.model.urdf.robot_to_urdf and robocal.cache.cache_folder\n"
        "assert hecal.batch.refine_batch.__module__ == 'hecal.ml.refine'\n"
        "try:\n"
        "    hecal.no_such_name\n"
        "    raise SystemExit('no AttributeError')\n"
        "except AttributeError as e:\n"
        "    assert 'no_such_name' in str(e)\n"
    )
    _python(code)
