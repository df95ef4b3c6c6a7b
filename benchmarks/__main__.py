"""``python -m benchmarks all`` runs every benchmark; ``python -m benchmarks NAME [ARGS]`` one."""

import sys

from benchmarks.runner import run_scripts

SCRIPTS = {
    "hecal_closed_form": "closed forms vs cv2.calibrateHandEye",
    "hecal_refine": "closed form + ML vs the OpenCV loop",
    "hecal_latency": "hecal calibrate from the command line: first run, cached, warm",
    "compile_budget": "each first answer's wait (programs, trace / lower / compile) vs budget",
    "dynid_regressor": "regressor / RNEA / normal equations vs Pinocchio",
    "normal_equations": "dynid's normal equations alone (any device)",
    "sweep": "the sweep engine vs the OpenCV loop",
}

if __name__ == "__main__":
    sys.exit(run_scripts("benchmarks", SCRIPTS))
