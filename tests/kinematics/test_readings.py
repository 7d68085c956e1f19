"""The reading model: the Hall interpolation error of the abduction motor."""

from __future__ import annotations

import numpy as np

from spfinger.kinematics.readings import hall_error


def test_hall_error_is_one_harmonic_of_the_reading():
    P = 0.2
    r = np.array([0.0, P / 4, P / 2, P, 1.3 * P])
    h = hall_error(r, P, np.array([2e-3, 5e-4]))
    np.testing.assert_allclose(h[:4], [5e-4, 2e-3, -5e-4, 5e-4], atol=1e-15)
    assert h[4] == hall_error(np.array([0.3 * P]), P, np.array([2e-3, 5e-4]))[0]
    # the motor is the reading less the error, to second order in it
    x = 0.0371
    reading = x + hall_error(np.array(x), P, np.array([2e-3, 5e-4]))
    back = reading - hall_error(reading, P, np.array([2e-3, 5e-4]))
    assert abs(back - x) < 2 * np.pi / P * (2e-3**2 + 5e-4**2)
