"""spfinger: the command line and end-to-end workflows on top of the packages.

This layer wires ``kinematics``, ``calib``, ``planners``, ``drivers`` and ``sim`` together and
holds no algorithm of its own.
"""

__version__ = "0.1.0"
