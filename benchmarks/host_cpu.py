"""How much of this machine's CPU time the hypervisor kept while a benchmark measured (steal).

This machine is a virtual one: its host runs other guests on the same physical cores, and the time a
virtual CPU wanted to run but the host ran something else is counted as "steal" in /proc/stat. The
benchmarks here measure wall-clock ratios, so a minute in which the host keeps a quarter of the time
makes the same code look a third slower (benchmarks/README.md, "the host's share"). Each benchmark
prints its measuring window's shares beside its figures, so a figure can be read with the minute it
was measured in. Where /proc/stat is not there (not Linux) nothing is printed.
"""

from __future__ import annotations

from pathlib import Path

_FIELDS = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")


def snapshot() -> list[int] | None:
    """The machine's cumulative CPU times (clock ticks, all CPUs), or None without /proc/stat."""
    try:
        first = Path("/proc/stat").read_text().splitlines()[0].split()
    except (OSError, IndexError):
        return None
    if first[0] != "cpu" or len(first) < 1 + len(_FIELDS):
        return None
    return [int(value) for value in first[1:1 + len(_FIELDS)]]


def shares(before: list[int] | None, after: list[int] | None) -> dict[str, float] | None:
    """Percent of all CPU time between two snapshots: busy (ours, user + system + interrupts), idle
    (with I/O wait) and steal (the host's)."""
    if before is None or after is None:
        return None
    delta = dict(zip(_FIELDS, (b - a for a, b in zip(before, after, strict=True)), strict=True))
    total = sum(delta.values())
    if total <= 0:
        return None
    busy = delta["user"] + delta["nice"] + delta["system"] + delta["irq"] + delta["softirq"]
    return {"busy": round(100.0 * busy / total, 1),
            "idle": round(100.0 * (delta["idle"] + delta["iowait"]) / total, 1),
            "steal": round(100.0 * delta["steal"] / total, 1)}


# Above this steal the window's wall-clock figures say more about the host than about the code: the
# stack ran 2.0x with the host taking 21 % and 12.7x a minute later at 0 % (benchmarks/README.md).
STEAL_WARNING_PERCENT = 5.0


def describe(measured: dict[str, float] | None) -> str:
    """One line for a report; empty when nothing was measured."""
    if measured is None:
        return ""
    line = (f"the host's share of the CPUs in the window (steal): {measured['steal']:.1f} % "
            f"(busy {measured['busy']:.1f} %, idle {measured['idle']:.1f} %)")
    if measured["steal"] > STEAL_WARNING_PERCENT:
        line += f"; above {STEAL_WARNING_PERCENT:g} %, the host, not the code, sets this window's figures"
    return line
