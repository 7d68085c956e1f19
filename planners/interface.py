"""The finger interface the planners talk to.

Both the CAN driver (``drivers``) and the simulated finger (``sim``) satisfy this protocol
structurally, without importing the planners, so the same planner code runs on hardware,
on simulated drives behind a CAN bus, and on the bare simulator.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Finger"]


@runtime_checkable
class Finger(Protocol):
    """A 3-motor finger driven at a fixed control period.

    Units are the kinematic ones: m1 rad, m2 and m3 mm (and per second for velocities).
    Readings are raw motor readings: the kinematic zero is at the parameter file's offsets.
    """

    @property
    def period(self) -> float:
        """Control period, s."""
        ...

    def read_encoders(self) -> np.ndarray:
        """Motor readings (3,)."""
        ...

    def command_positions(self, motors: np.ndarray) -> None:
        """Move each motor to a position (3,) in the drives' position mode."""
        ...

    def command_velocities(self, velocities: np.ndarray) -> None:
        """Run each motor at a velocity (3,) in the drives' velocity mode."""
        ...

    def stop(self) -> None:
        """Stop all motors now (quick stop)."""
        ...

    def sync(self) -> float:
        """Wait for the next control cycle; return the time since start, s."""
        ...
