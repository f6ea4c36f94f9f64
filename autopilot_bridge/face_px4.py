"""The PX4 face: PX4 SITL's MAVLink manners.

PX4's behaviour is what `mavlink_gcs` does by default (HEARTBEAT with MAV_AUTOPILOT_PX4 and the
(main, sub) custom mode of `topics.NavState`, the "normal" and "onboard" stream sets, bytewise
parameter encoding, PX4 parameter names, COMMAND_ACK wording), so this face adds nothing and
changes nothing: it exists so that both personalities are chosen, documented and tested alike.
"""

from __future__ import annotations

from autopilot_bridge.face import Face


class Px4Face(Face):
    name = "px4"
