"""The reference values notebook 03 quotes, checked here (the notebook prints, this asserts)."""

import runpy
from pathlib import Path

import numpy as np

import dynid

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"

# SymPyBotics' golden PUMA 560 test (cdsousa/SymPyBotics, sympybotics/tests/test_results.py,
# test_puma_dh_num_geo_kin_dyn): Corke's Robotics Toolbox torques (rne) at this state for the
# standard-DH PUMA with Corke's link parameters, no friction, no motor inertia.
PUMA_Q = [0.7504516826728697, 0.8395156106908136, 0.16851233582594916, 0.3849629637427072,
          0.5252993946810777, 0.6701207256444748]  # fmt: skip
PUMA_QD = [0.24721855939629367, 0.9805915670454258, 0.9895299755642817, 0.7861135739668947,
           0.273842245476577, 0.17182358900767503]  # fmt: skip
PUMA_QDD = [0.707405815485141, 0.25295715193420953, 0.9763909835998361, 0.8412822676113918,
            0.4867768296473465, 0.11480270540937143]  # fmt: skip
PUMA_TAU = [0.986185688341252, 16.1055550633721, -6.54839494827661, 0.00626452648190803,
            -0.0208972707132494, 5.59805923645945e-5]  # fmt: skip


def _notebook_state(monkeypatch):
    """``q0, qd0, qdd0`` as notebook 03's generator writes them (its cell run without the print)."""
    monkeypatch.syspath_prepend(str(NOTEBOOKS))
    cells = runpy.run_path(str(NOTEBOOKS / "_make_03_robot_models_and_regressor.py"))["CELLS"]
    src = next(s for kind, s in cells if kind == "code" and "q0 = [" in s)
    ns = {}
    exec("\n".join(line for line in src.splitlines() if not line.startswith("print(")), ns)
    return ns["q0"], ns["qd0"], ns["qdd0"]


def test_the_notebook_prints_the_state_of_the_reference(monkeypatch):
    q0, qd0, qdd0 = _notebook_state(monkeypatch)
    assert (q0, qd0, qdd0) == (PUMA_Q, PUMA_QD, PUMA_QDD)


def test_puma560_torques_match_corkes_toolbox():
    rb = dynid.models.puma560().without_friction()
    tau = np.asarray(rb.inverse_dynamics(PUMA_Q, PUMA_QD, PUMA_QDD))
    # the published values carry 15 significant digits; float64 arithmetic on this state
    # agrees to ~1e-13 N m
    np.testing.assert_allclose(tau, PUMA_TAU, rtol=0, atol=1e-10)
