"""What a MAVLink personality ("face") may change, and how one is chosen at start.

A face is the autopilot's MAVLink manners, not a second autopilot: the estimator, controllers,
commander and failsafes underneath are the same. `mavlink_gcs` keeps the shared protocol machinery
(streams, parameters, missions, commands, offboard) and asks the face first at a few points: a
message handler, a command, a message builder, a status text, the parameter list, the stream
rates. Where the face has nothing to say (None), the shared machinery answers, and that shared
behaviour is PX4's, so the PX4 face is the thin one (heartbeat, modes, version).
"""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common

if TYPE_CHECKING:
    from autopilot_bridge.commander import CommandResult
    from autopilot_bridge.mavlink_gcs import LinkState, MavlinkGcs

PERSONALITIES = ("px4", "ardupilot")


class Face:
    """The default answers: none, so that mavlink_gcs's shared (PX4) behaviour applies."""

    name = "base"
    dialect: ModuleType = common
    extra_message_ids: dict[int, str] = {}  # noqa: RUF012 - read-only class data

    def __init__(self) -> None:
        self.gcs: MavlinkGcs | None = None

    def attach(self, gcs: MavlinkGcs) -> None:
        self.gcs = gcs

    def stream_rates(self, kind: str) -> dict[str, float] | None:
        """Default stream rates (Hz) of a link of `kind` ("gcs", "api", "tcp"); None: the shared ones."""
        return None

    def handler(self, kind: str) -> Callable | None:
        """A face's own handler for a message type (lower case), called (ls, msg, address, sender)."""
        return getattr(self, f"on_{kind}", None)

    def command(
        self, ls: LinkState, address, sender, command: int, p: list[float], frame: int | None
    ) -> CommandResult | None:
        """A COMMAND_LONG / COMMAND_INT this face answers its own way; None: the shared answer."""
        return None

    def builder(self, name: str) -> Callable | None:
        """A face's own builder for message `name` (lower case): a generator of encoded messages."""
        return getattr(self, f"build_{name}", None)

    def text(self, text: str) -> str:
        """A STATUSTEXT as this autopilot words it."""
        return text

    def params(self, table):
        """The parameter list as this face presents it (names, order, wire encoding)."""
        return table

    def mission_reply(self, reply):
        """A mission-protocol reply on its way out (a face may number items differently)."""
        return reply

    def mission_seq_out(self, seq: int) -> int:
        """The number a ground station knows the flight stack's mission item `seq` by."""
        return seq


def make_face(personality: str) -> Face:
    """The face of `personality` (one of PERSONALITIES)."""
    if personality == "px4":
        from autopilot_bridge.face_px4 import Px4Face

        return Px4Face()
    if personality == "ardupilot":
        from autopilot_bridge.face_ardupilot import ArduPilotFace

        return ArduPilotFace()
    raise ValueError(f"unknown personality {personality!r}: expected one of {', '.join(PERSONALITIES)}")
