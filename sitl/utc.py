"""UTC of the simulation: the start epoch that HIL_GPS time and the magnetic model's date derive from.

PX4 copies HIL_GPS.time_usec into its UTC time (`SimulatorMavlink::handle_message_hil_gps`:
`gps.time_utc_usec = hil_gps.time_usec`), so the simulator sends UTC microseconds there: the start
epoch plus the simulation time, which keeps a lockstep run's UTC advancing with the simulation and a
seeded run bit-identical once the epoch is given. Pure: no clock is read here.
"""

from __future__ import annotations

import datetime as dt

_EPOCH = dt.datetime(1970, 1, 1, tzinfo=dt.timezone.utc)


def parse_utc(text: str) -> dt.datetime:
    """An ISO 8601 date and time ('2026-06-01T12:00:00Z', '2026-06-01 12:00+02:00', '2026-06-01').

    A time without an offset is taken as UTC. Raises ValueError with what was expected.
    """
    value = text.strip()
    if value.endswith(("Z", "z")):
        value = value[:-1] + "+00:00"
    try:
        when = dt.datetime.fromisoformat(value)
    except ValueError:
        raise ValueError(
            f"expected an ISO 8601 UTC date and time such as '2026-06-01T12:00:00Z', got {text!r}"
        ) from None
    if when.tzinfo is None:
        when = when.replace(tzinfo=dt.timezone.utc)
    when = when.astimezone(dt.timezone.utc)
    if not 1980 <= when.year < 2100:
        raise ValueError(f"expected a date between 1980 and 2099 (GPS era), got {text!r}")
    return when


def epoch_usec(when: dt.datetime) -> int:
    """Microseconds since 1970-01-01 UTC, exact (integer arithmetic, no float rounding)."""
    delta = when - _EPOCH
    return (delta.days * 86400 + delta.seconds) * 1_000_000 + delta.microseconds


def from_epoch_usec(usec: int) -> dt.datetime:
    return _EPOCH + dt.timedelta(microseconds=usec)


def decimal_year(when: dt.datetime) -> float:
    """The date as a decimal year (2026.5 is about 2 July 2026), the time argument of the WMM."""
    start = dt.datetime(when.year, 1, 1, tzinfo=dt.timezone.utc)
    end = dt.datetime(when.year + 1, 1, 1, tzinfo=dt.timezone.utc)
    return when.year + (when - start) / (end - start)
