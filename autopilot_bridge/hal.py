"""The hardware abstraction layer: what the flight software needs from "hardware", and nothing more.

Sensors come in as samples (topics.ImuSample, GpsSample, TruthSample); motor commands go out. The
only implementation today is hil_link.HilLink (PX4's simulator protocol over TCP); a serial HITL
link or real drivers would implement the same few methods.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from autopilot_bridge.topics import GpsSample, ImuSample, TruthSample

Sample = ImuSample | GpsSample | TruthSample


class Hal(Protocol):
    @property
    def connected(self) -> bool: ...

    def fileno(self) -> int:
        """A descriptor to wait on for incoming samples (-1 while disconnected)."""
        ...

    def connect(self) -> bool:
        """Try once to (re)connect; True when connected."""
        ...

    def read(self) -> list[Sample]:
        """The samples that have arrived, in order (empty if none, or the link just dropped)."""
        ...

    def write_motors(self, time_usec: int, commands: np.ndarray, armed: bool) -> None:
        """Motor commands 0..1 for the sensor sample stamped `time_usec`."""
        ...

    def write_heartbeat(self) -> None: ...

    def close(self) -> None: ...
