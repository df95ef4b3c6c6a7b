"""The OpenCV adapter of the experiments: OpenCV's console log silenced, its level restored."""

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from experiments import opencv  # noqa: E402


def _degenerate(n=6):
    """Poses that differ by translations only: no informative rotation for any AX = XB method."""
    A = np.tile(np.eye(4), (n, 1, 1))
    A[:, :3, 3] = np.linspace(0.0, 0.5, n)[:, None]
    B = A.copy()
    return A, B


def test_degenerate_data_print_nothing_from_opencv(capfd):
    before = cv2.utils.logging.getLogLevel()
    capfd.readouterr()
    # unsilenced, OpenCV logs "Hand-eye calibration failed! Not enough informative motions"
    # for these (checked below, so the assertion on the adapter cannot pass vacuously)
    Ai = np.linalg.inv(_degenerate()[1])
    A = _degenerate()[0]
    cv2.calibrateHandEye(
        list(A[:, :3, :3]), list(A[:, :3, 3:]), list(Ai[:, :3, :3]), list(Ai[:, :3, 3:])
    )
    raw = capfd.readouterr()
    assert "informative motions" in raw.err + raw.out

    A, B = _degenerate()
    # the methods that return a (meaningless) estimate here; Andreff, Shah and Li raise cv2.error
    # on these poses (OpenCV's own exception, propagated by the adapter)
    for method in ("tsai", "park", "horaud", "daniilidis"):
        X, Z = opencv.estimate(A, B, method)
        assert X.shape == (4, 4) and Z is None
    with pytest.raises(cv2.error):
        opencv.estimate(A, B, "shah")
    out = capfd.readouterr()
    assert out.err == "" and out.out == "", (out.err + out.out)[:500]
    assert cv2.utils.logging.getLogLevel() == before


def test_quiet_restores_the_log_level_after_an_error():
    before = cv2.utils.logging.getLogLevel()
    with pytest.raises(RuntimeError):
        with opencv.quiet():
            assert cv2.utils.logging.getLogLevel() == cv2.utils.logging.LOG_LEVEL_SILENT
            raise RuntimeError
    assert cv2.utils.logging.getLogLevel() == before


def test_unknown_method_is_named():
    A, B = _degenerate()
    with pytest.raises(ValueError, match="unknown OpenCV method 'nope'"):
        opencv.estimate(A, B, "nope")


def test_overlapping_quiet_blocks_in_two_threads_restore_the_level():
    """Thread a enters, thread b enters, a leaves, b leaves: the order in which a save-and-restore
    per block would restore the silent level that b saw, leaving OpenCV silenced for good."""
    import threading

    before = cv2.utils.logging.getLogLevel()
    a_in, b_in, a_out = threading.Event(), threading.Event(), threading.Event()

    def a():
        with opencv.quiet():
            a_in.set()
            b_in.wait(10)
        a_out.set()

    def b():
        a_in.wait(10)
        with opencv.quiet():
            b_in.set()
            a_out.wait(10)
            assert cv2.utils.logging.getLogLevel() == cv2.utils.logging.LOG_LEVEL_SILENT

    threads = [threading.Thread(target=f) for f in (a, b)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(20)
    assert a_out.is_set() and b_in.is_set()
    assert cv2.utils.logging.getLogLevel() == before
