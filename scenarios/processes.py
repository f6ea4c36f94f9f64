"""Child processes that cannot outlive the process that started them.

`tethersim up` and the scenario runner start the physics server, the autopilot and the telemetry
tools in sessions of their own (so that Ctrl-C reaches only the parent, which stops them in order).
If the parent is killed outright it can stop nothing: on Linux the kernel then sends each child
SIGTERM (PR_SET_PDEATHSIG), so a killed launcher never leaves a simulator running on the machine.
"""

from __future__ import annotations

import ctypes
import signal
import sys

_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """A `preexec_fn` for subprocess.Popen: SIGTERM this child when its parent dies (Linux only)."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
