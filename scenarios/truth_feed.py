"""The runner's Zenoh side: the physics server's truth samples in, fault commands out.

Truth (`tethersim/<vehicle>/truth/state`, JSON, sitl/truth.py) arrives on Zenoh's threads and is
queued here; the runner takes it in order. Fault and wind commands go out as queries on
`tethersim/<vehicle>/command/fault`: the server answers once the command is queued, and it applies
queued commands before its next physics step, so a command sent while the server holds a frame acts
at that frame.
"""

from __future__ import annotations

import json
import queue
import time

import zenoh

from sitl import json_text, zenoh_link


class TruthFeed:
    def __init__(self, endpoint: str, vehicle: str) -> None:
        config = zenoh_link.session_config("peer", connect=[endpoint], multicast_scouting=False)
        self.session = zenoh.open(config)
        self.vehicle = vehicle
        # Decoded on Zenoh's thread as they arrive, while the runner's thread waits on its sockets: the
        # JSON (4 kB a frame) is then off the lockstep's serial path, which the runner is on.
        self.samples: queue.SimpleQueue[dict | bytes] = queue.SimpleQueue()
        self._subscriber = self.session.declare_subscriber(
            zenoh_link.truth_key(vehicle, "state"), self._on_sample
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        try:
            decoded = json_text.decode(payload)
        except ValueError:
            decoded = None
        # Anything but an object goes on as bytes: take() decodes it again and raises, or returns it,
        # on the runner's thread, as it always did.
        self.samples.put(decoded if isinstance(decoded, dict) else payload)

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

    def take(self, timeout: float) -> dict | None:
        """The next truth sample (decoded), waiting up to `timeout` s; None if none came."""
        try:
            payload = self.samples.get(timeout=timeout) if timeout > 0 else self.samples.get_nowait()
        except queue.Empty:
            return None
        return payload if isinstance(payload, dict) else json_text.decode(payload)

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
        try:
            self._subscriber.undeclare()
        except Exception:  # already gone with the session
            pass
        self.session.close()
