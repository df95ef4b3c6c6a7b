"""``python -m validation all`` runs every validation script; ``python -m validation NAME [ARGS]``
one (each prints the evidence quoted in the issues; minutes each)."""

import sys

from benchmarks.runner import run_scripts

SCRIPTS = {
    "hecal_ethz": "real ethz data, every method",
    "hecal_refine_evidence": "OpenCV protocol, CRLB efficiency",
    "hecal_coverage": "Laplace / posterior coverage",
    "hecal_screw_evidence": "screw-axis solver vs the bound, speed, consistency",
    "hecal_time_evidence": "clock offset and drift with X and Z: bound, coverage, ethz",
    "hecal_planning_evidence": "planned vs random vs star poses, realised vs predicted, online",
    "dynid_panda": "real Panda log, held-out torques",
    "dynid_med7": "real KUKA Med 7 log without time: gravity, friction, held-out vs KUKA",
    "dynid_residual_evidence": "Panda log with and without the high-order residual",
    "dynid_tx90_crlb": "simulated TX90 vs the bound",
    "dynid_sampling": "effect of each sampling impairment",
    "dynid_transmission_evidence": "coupled-wrist TX90 motor-side logs, drive gains",
    "dynid_covariance_evidence": "base-parameter covariance coverage, impairment sweep",
    "dynid_overfitting_evidence": "overfitting verdict: false alarms (true model), detection",
}

if __name__ == "__main__":
    sys.exit(run_scripts("validation", SCRIPTS))
