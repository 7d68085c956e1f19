"""The one exception hierarchy of spfinger.

Every error the toolchain raises on purpose derives from :class:`SpfingerError`, so a
caller (or the CLI) can catch one class and print one line. It lives here because
``kinematics`` sits at the bottom of the dependency graph; the other packages subclass it.
"""

from __future__ import annotations

__all__ = [
    "InputError",
    "LimitError",
    "LoopClosureError",
    "ParameterError",
    "SpfingerError",
    "UnreachableError",
]


class SpfingerError(Exception):
    """Base class of every error spfinger raises deliberately."""


class InputError(SpfingerError, ValueError):
    """Bad user input: a file, a row, a column or a value that cannot be used.

    Parameters
    ----------
    message : str
        What is wrong, in one line.
    source : str, optional
        File (or other origin) of the bad input.
    line : int, optional
        Line of the file as an editor numbers it (the header is line 1).
    column : str, optional
        Column or key that holds the bad value.
    value : object, optional
        The offending value.
    """

    def __init__(
        self,
        message: str,
        *,
        source: str | None = None,
        line: int | None = None,
        column: str | None = None,
        value: object = None,
    ) -> None:
        self.message = message
        self.source = source
        self.line = line
        self.column = column
        self.value = value
        where = []
        if source is not None:
            where.append(str(source))
        if line is not None:
            where.append(f"line {line}")
        if column is not None:
            # a command-line option is named as one; anything else is a column or a key
            where.append(f"option {column}" if column.startswith("--") else
                         f"column {column!r}")
        prefix = ", ".join(where)
        text = f"{prefix}: {message}" if prefix else message
        if value is not None:
            text += f" (value: {value!r})"
        super().__init__(text)


class ParameterError(InputError):
    """A parameter file or parameter set is malformed or describes an unusable finger."""


class LoopClosureError(SpfingerError, ValueError):
    """A kinematic loop cannot close for the given input.

    Attributes
    ----------
    loop : int
        Which loop (1..4, docs/kinematics.md numbering; 1 = rod l2 / q2 ... 4 = rod l5 / q4).
    index : int or None
        Index of the first failing pose in a batch (0-based), None for a single pose.
    pose : numpy.ndarray
        The input (motors or joints) of that pose.
    gap_mm : float
        How far the loop is from closing: the rod length minus the nearest reachable
        distance (positive: rod too long, negative: too short), in mm.
    failed : numpy.ndarray of bool
        Mask over the batch of every pose that failed this loop.
    """

    def __init__(
        self,
        loop: int,
        index: int | None,
        pose: object,
        gap_mm: float,
        failed: object = None,
        what: str = "motors",
    ) -> None:
        self.loop = loop
        self.index = index
        self.pose = pose
        self.gap_mm = float(gap_mm)
        self.failed = failed
        at = "" if index is None else f" at pose {index}"
        super().__init__(
            f"loop {loop} cannot close{at} ({what} {pose}): {abs(self.gap_mm):.4g} mm "
            f"{'too long' if self.gap_mm > 0 else 'too short'} to close"
        )


class UnreachableError(SpfingerError, ValueError):
    """A fingertip point has no inverse-kinematics solution inside the finger's limits."""

    def __init__(self, message: str, index: int | None = None, failed: object = None) -> None:
        self.index = index
        self.failed = failed
        super().__init__(message)


class LimitError(SpfingerError, ValueError):
    """A motor reading or command lies outside the declared motor limits."""

    def __init__(self, message: str, index: int | None = None, failed: object = None) -> None:
        self.index = index
        self.failed = failed
        super().__init__(message)
