"""Motor units: encoder counts ↔ kinematic units (rad for abduction, mm for the sliders).

Configured in one place for the driver and the simulated drives. The paper names the parts
(Faulhaber 1226 BLDC on the abduction through 3-D printed 1:1 miter gears with analog Hall
feedback only; 0824 BLDC motors with 4096-count incremental encoders on 08L-SL lead screws)
but not gear ratios or screw pitch; the figures below are assumptions, marked as such, and a
deployment overrides them with :func:`finger_units`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property

__all__ = ["FINGER_UNITS", "AxisUnits", "finger_units"]


@dataclass(frozen=True)
class AxisUnits:
    """How one axis turns encoder counts into its kinematic unit.

    Parameters
    ----------
    name : str
        ``"m1"``, ``"m2"`` or ``"m3"``.
    unit : {"rad", "mm"}
    counts_per_motor_rev : float
        Encoder (or interpolated Hall) increments per motor revolution.
    gear_ratio : float
        Motor revolutions per gearhead output revolution.
    output_per_rev : float
        Kinematic units per gearhead output revolution: the lead-screw pitch (mm/rev) or
        ``2π / miter_ratio`` (rad/rev).
    feedback : {"encoder", "hall"}
        Hall-only feedback is coarse and has a cyclic interpolation error (see sim).
    hall_cycles_per_motor_rev : float
        Periods of that interpolation error per motor revolution (the motor's pole pairs:
        the analog Hall signals repeat once per electrical revolution).
    """

    name: str
    unit: str
    counts_per_motor_rev: float
    gear_ratio: float
    output_per_rev: float
    feedback: str = "encoder"
    hall_cycles_per_motor_rev: float = 2.0

    @property
    def hall_period(self) -> float | None:
        """Output travel (rad or mm) of one period of the Hall interpolation error; None
        for an encoder axis."""
        if self.feedback != "hall":
            return None
        return self.output_per_rev / (self.gear_ratio * self.hall_cycles_per_motor_rev)

    # cached: the control cycle converts every reading and command through it (a frozen
    # dataclass still takes a cached_property, which writes past __setattr__)
    @cached_property
    def counts_per_unit(self) -> float:
        """Encoder counts per rad or per mm at the output."""
        return self.counts_per_motor_rev * self.gear_ratio / self.output_per_rev

    @cached_property
    def resolution(self) -> float:
        """One count in rad or mm."""
        return 1.0 / self.counts_per_unit

    def to_counts(self, value: float) -> int:
        """Nearest whole count of an output value (rad or mm)."""
        return int(round(value * self.counts_per_unit))

    def from_counts(self, counts: float) -> float:
        return counts / self.counts_per_unit


FINGER_UNITS: tuple[AxisUnits, AxisUnits, AxisUnits] = (
    # abduction: analog Hall interpolation (3000/rev, assumed), 16:1 gearhead (assumed),
    # 1:1 miter gears; a 2-pole-pair BLDC (assumed): the Hall error repeats twice per rev
    AxisUnits("m1", "rad", 3000.0, 16.0, 2.0 * math.pi, feedback="hall"),
    # sliders: 4096-count encoder (paper), 16:1 gearhead and 0.5 mm lead-screw pitch (assumed)
    AxisUnits("m2", "mm", 4096.0, 16.0, 0.5),
    AxisUnits("m3", "mm", 4096.0, 16.0, 0.5),
)


def finger_units(**overrides: dict) -> tuple[AxisUnits, AxisUnits, AxisUnits]:
    """The finger's units with per-axis field overrides, e.g.
    ``finger_units(m2={"output_per_rev": 0.25})``."""
    out = []
    for ax in FINGER_UNITS:
        out.append(replace(ax, **overrides.get(ax.name, {})))
    return tuple(out)  # type: ignore[return-value]
