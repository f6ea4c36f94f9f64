"""The dashboard server's handling of its pages: one that stops taking frames is closed, so it reconnects.

The page's socket is a stand-in here (what is tested is the server's decision, not aiohttp); the real
page and server meet in test_dashboard.py.
"""

from __future__ import annotations

import asyncio

from sitl.telemetry.dashboard import SEND_TIMEOUT_S, Dashboard, TelemetryStore


class Page:
    """A WebSocket whose page takes frames, or (stalled) never finishes taking one."""

    def __init__(self, stalled: bool) -> None:
        self.stalled, self.closed, self.sent = stalled, False, 0

    async def send_str(self, text: str) -> None:
        if self.stalled:
            await asyncio.sleep(10 * SEND_TIMEOUT_S)
        self.sent += 1

    async def close(self) -> None:
        self.closed = True


def test_a_stalled_page_is_closed_and_the_others_keep_their_frames() -> None:
    dashboard = Dashboard(TelemetryStore(), 10.0, None)
    stalled, healthy = Page(stalled=True), Page(stalled=False)
    dashboard.clients[stalled] = None
    dashboard.clients[healthy] = None

    async def two_pushes() -> None:
        await dashboard.push()
        await dashboard.push()
        await asyncio.sleep(0)  # the close runs as its own task

    asyncio.run(two_pushes())
    assert stalled.closed and stalled not in dashboard.clients
    assert not healthy.closed and healthy.sent == 2 and healthy in dashboard.clients
