"""The runner's Zenoh side: meeting the physics server, and its fault and wind commands.

Fault and wind commands go out as queries on `tethersim/<vehicle>/command/fault`: the server answers
once the command is queued, and it applies queued commands before its next physics step, so a command
sent while the server holds a frame acts from that frame on. The truth samples the recording is built
from come over the frame hold (sitl/frame_hold.py), all of them and in order; Zenoh's truth topic is
for everyone else.
"""

from __future__ import annotations

import json
import time

import zenoh

from sitl import zenoh_link


class ServerChannel:
    def __init__(self, endpoint: str, vehicle: str) -> None:
        config = zenoh_link.session_config("peer", connect=[endpoint], multicast_scouting=False)
        self.session = zenoh.open(config)
        self.vehicle = vehicle

    def wait_for_server(self, timeout: float) -> bool:
        """Until the server's queryable answers a config query (the session has met the server)."""
        deadline = time.monotonic() + timeout
        key = zenoh_link.truth_key(self.vehicle, "config")
        while time.monotonic() < deadline:
            for reply in self.session.get(key, timeout=1.0):
                if reply.ok is not None:
                    return True
            time.sleep(0.1)
        return False

    def inject(self, command_json: str, timeout: float = 5.0) -> str | None:
        """Send a fault/wind command; None once the server queued it, else why not."""
        key = zenoh_link.command_key(self.vehicle, "fault")
        for reply in self.session.get(key, payload=command_json, timeout=timeout):
            if reply.ok is None:
                continue
            try:
                answer = json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                return "unreadable answer from the physics server"
            return None if answer.get("accepted") else str(answer.get("message", "refused"))
        return f"the physics server did not answer within {timeout:g} s"

    def close(self) -> None:
        self.session.close()
