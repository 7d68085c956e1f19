"""The control loop's process priority: every thread's, and a clear note when not allowed.

Each case runs in a child interpreter: a niceness is the process's for good."""

import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="per-thread niceness is Linux's")


def _child(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_every_thread_takes_the_niceness_and_so_do_threads_started_later():
    # a higher niceness is always allowed; os.nice() alone would change the calling
    # thread only (a notifier's or heartbeat's thread started before would keep its own)
    out = _child("""
        import os, threading
        from spfinger.drivers.priority import raise_priority
        hold = threading.Event()
        early = threading.Thread(target=hold.wait); early.start()
        now, note = raise_priority(os.getpriority(os.PRIO_PROCESS, 0) + 3)
        late = threading.Thread(target=hold.wait); late.start()
        nice = {os.getpriority(os.PRIO_PROCESS, t.native_id) for t in (early, late)}
        nice.add(os.getpriority(os.PRIO_PROCESS, 0))
        hold.set()
        print(now, sorted(nice), repr(note))
    """)
    now, rest = out.split(" ", 1)
    assert rest == f"[{now}] ''", out


def test_a_priority_not_allowed_says_what_to_do_and_keeps_the_default():
    out = _child("""
        import os
        if os.geteuid() == 0:
            os.setuid(65534)          # as a user without the right to raise priority
        from spfinger.drivers.priority import raise_priority
        before = os.getpriority(os.PRIO_PROCESS, 0)
        now, note = raise_priority(-20)
        print(before == now, note)
    """)
    assert out.startswith("True could not set niceness -20"), out
    assert "CAP_SYS_NICE" in out


def test_the_cli_refuses_a_niceness_out_of_range():
    out = subprocess.run([sys.executable, "-m", "spfinger", "run-hand", "x.yaml", "--nice",
                          "30"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--nice: must be -20-19 (got 30)" in out.stderr, out.stderr
