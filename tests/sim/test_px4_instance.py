"""Which PX4 SITL instance a run takes: the first whose lock no PX4 holds."""

import subprocess
import sys
import tempfile
from pathlib import Path

from paddypilot.sim.px4_sitl import free_instance

# What PX4 itself does with /tmp/px4_lock-N while it runs: a POSIX record lock.
_HOLD_LIKE_PX4 = """
import fcntl, sys, time
f = open(sys.argv[1], "a")
fcntl.lockf(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
print("held", flush=True)
time.sleep(30)
"""


def test_an_instance_a_running_px4_holds_is_not_taken():
    n = free_instance()
    lock = Path(tempfile.gettempdir()) / f"px4_lock-{n}"
    holder = subprocess.Popen([sys.executable, "-c", _HOLD_LIKE_PX4, str(lock)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        assert free_instance() > n
    finally:
        holder.kill()
        holder.wait()
    assert free_instance() == n  # the kernel drops the lock with its holder
