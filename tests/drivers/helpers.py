"""What the tests that watch a controller in another process share."""

from __future__ import annotations

import struct
import time
from typing import Any


def wait_until_moving(watcher: Any, controller: Any, frames: int = 50,
                      timeout: float = 60.0) -> None:
    """Return once ``frames`` velocity RPDOs (0x401-0x403) with a nonzero target have
    passed on ``watcher`` (a python-can bus): the drives are enabled and moving. Fails if
    ``controller`` (a Popen) ends first or ``timeout`` s pass."""
    deadline = time.monotonic() + timeout
    moving = 0
    while moving < frames:
        msg = watcher.recv(1.0)
        assert time.monotonic() < deadline and controller.poll() is None, \
            "the controller never got the finger moving"
        if msg is not None and 0x401 <= msg.arbitration_id <= 0x403 and \
                struct.unpack_from("<i", msg.data, 0)[0] != 0:
            moving += 1
