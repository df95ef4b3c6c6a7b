"""The exceptions and warnings of hecal that users catch or filter (re-exported by ``hecal``).

Each one is a ``ValueError`` / ``UserWarning`` subclass, so code written against the plain types
keeps working, and each carries the facts its message states as attributes.
"""

from __future__ import annotations

__all__ = [
    "DegenerateMotionError",
    "InconsistentDataError",
    "NoiseOverstatedWarning",
    "NotIdentifiableWarning",
    "TimingNotObservableError",
]


class DegenerateMotionError(ValueError):
    """The motions do not determine the unknowns (pure translation, parallel rotation axes).

    ``kind``: ``"pure_translation"``, ``"too_few"``, ``"planar"`` or ``"rank"``; ``direction``: the
    unobservable direction in words (e.g. ``"translation of X along n = [0, 0, 1] and rotation of
    X about n"``). Raised by every entry point unless it is given ``on_degenerate="warn"``.
    """

    def __init__(self, message: str, kind: str = "rank", direction: str = ""):
        super().__init__(message)
        self.kind = kind
        self.direction = direction


class InconsistentDataError(ValueError):
    """The measurements do not fit the stated model within their noise.

    ``reading``: the reading of the data that fits (``"robot poses inverted"``, ...), or ``None``
    when no reading fits (outliers, a wrong noise model, mis-paired streams); ``table``: the
    ``hecal.Diagnosis`` behind the decision.
    """

    def __init__(self, message: str, reading: str | None = None, table=None):
        super().__init__(message)
        self.reading = reading
        self.table = table


class NoiseOverstatedWarning(UserWarning):
    """The residuals are far below their chi-square distribution: the stated noise looks too
    large (most often rotation noise given in degrees), and the covariance with it.

    Not a ``hecal.ModelMismatchWarning`` (residuals far above their distribution: understated
    noise, outliers, wrong conventions): code that treats that one as an error keeps doing so
    for it alone, e.g. on noise-free synthetic data under a stated noise model.
    """


class NotIdentifiableWarning(UserWarning):
    """An estimate is returned although the data leave some direction undetermined
    (``on_degenerate="warn"``); its variance along that direction is infinite."""


class TimingNotObservableError(ValueError):
    """The data do not determine the time offset between the two streams (``hecal.data.timing``).

    ``kind``: ``"stop_and_go"`` (the robot is still at every sample of the slower stream),
    ``"constant_speed"`` (the angular speed has no feature to align) or ``"rank"`` (the joint
    information of X, Z and the time parameters is singular along a time direction). Raised by
    ``hecal.from_streams`` / ``hecal.calibrate`` unless the offset is fixed at a given value
    (``from_streams(..., time_offset=seconds, on_unobservable="fix")``).
    """

    def __init__(self, message: str, kind: str = "rank"):
        super().__init__(message)
        self.kind = kind
