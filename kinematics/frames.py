"""The measurement planes of the paper's cameras, in the base frame (one definition).

The flexion camera looks along base x and sees the y-z plane; the abduction camera looks
along base y and sees the x-z plane. ``u`` is the first in-plane axis, ``v`` the second
(a camera's image rows grow downwards, so its pixel v runs against this ``v``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["PLANE_AXES", "PLANE_NAMES", "plane_axes"]

PLANE_NAMES = ("flexion", "abduction")

#: (u, v) unit vectors of each plane, base frame.
PLANE_AXES: dict[str, tuple[np.ndarray, np.ndarray]] = {
    "flexion": (np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])),
    "abduction": (np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])),
}


def plane_axes(plane: str) -> tuple[np.ndarray, np.ndarray]:
    """Copies of the (u, v) axes of ``plane``.

    Raises
    ------
    spfinger.kinematics.errors.InputError
        For a plane other than flexion or abduction.
    """
    if plane not in PLANE_AXES:
        from spfinger.kinematics.errors import InputError

        raise InputError(f"unknown plane {plane!r} (flexion or abduction)", value=plane)
    u, v = PLANE_AXES[plane]
    return u.copy(), v.copy()
