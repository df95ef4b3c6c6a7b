"""The benchmark and validation scripts (repository root, not installed): importing one
changes no JAX option (they set them in ``main()``); ``python -m benchmarks`` and
``python -m validation`` list every script."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = sorted(
    f"{p.parent.name}.{p.stem}"
    for folder in ("benchmarks", "validation")
    for p in (ROOT / folder).glob("*.py")
    if not p.stem.startswith("_") and p.stem != "runner"
)


def test_importing_the_scripts_sets_no_jax_option():
    code = (
        "import importlib, sys\n"
        f"for m in {SCRIPTS!r}:\n"
        "    importlib.import_module(m)\n"
        "import jax\n"
        "print(jax.config.jax_enable_x64)\n"
    )
    env = {"JAX_PLATFORMS": "cpu", "PATH": "/usr/bin:/bin"}
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().splitlines()[-1] == "False"


@pytest.mark.parametrize("package", ["benchmarks", "validation"])
def test_the_package_runner_lists_every_script(package, monkeypatch):
    import importlib

    monkeypatch.syspath_prepend(str(ROOT))  # the scripts are not installed: run from the root
    listed = set(importlib.import_module(f"{package}.__main__").SCRIPTS)
    on_disk = {m.split(".", 1)[1] for m in SCRIPTS if m.startswith(package + ".")}
    assert listed == on_disk
