"""The runner's truth feed decodes on Zenoh's thread; what it cannot decode still fails on the runner's
thread, when taken, as it did when every sample was decoded there."""

from __future__ import annotations

import json
import queue
from types import SimpleNamespace

import pytest

from scenarios.truth_feed import TruthFeed


def _feed() -> TruthFeed:
    """The feed without a Zenoh session: only its queue and its two ends are under test."""
    feed = TruthFeed.__new__(TruthFeed)
    feed.samples = queue.SimpleQueue()
    return feed


def _sample(payload: bytes) -> SimpleNamespace:
    return SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: payload))


def test_samples_come_out_decoded_and_in_arrival_order() -> None:
    feed = _feed()
    for t in (4000, 8000, 12000):
        feed._on_sample(_sample(json.dumps({"time_usec": t, "status": "lockstep"}).encode()))
    assert [feed.take(0.0)["time_usec"] for _ in range(3)] == [4000, 8000, 12000]
    assert feed.take(0.0) is None


def test_a_sample_that_is_not_json_fails_when_taken_not_on_zenohs_thread() -> None:
    feed = _feed()
    feed._on_sample(_sample(b"{not json"))  # must not raise here: Zenoh's thread would swallow it
    feed._on_sample(_sample(b'{"time_usec": 4000}'))
    with pytest.raises(ValueError):
        feed.take(0.0)
    assert feed.take(0.0) == {"time_usec": 4000}  # the next one is still there


def test_json_that_is_not_an_object_is_returned_as_decoding_it_gives() -> None:
    feed = _feed()
    feed._on_sample(_sample(b"[1, 2]"))
    assert feed.take(0.0) == [1, 2]
