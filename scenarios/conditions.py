"""The `when` / `wait_until` conditions of a scenario: a tiny grammar, parsed once, evaluated per sample.

    condition := clause ("and" clause)*
    clause    := FLAG | QUANTITY OP NUMBER          OP is one of < <= > >= ==
    FLAG      := landed | in_air | armed | disarmed | reached
    QUANTITY  := time | altitude | north | east | down | speed | climb_rate | position_error
                 | tension | tilt_deg | theta_max_deg

`reached` is true when the vehicle is within the autopilot's acceptance radii of its current
target. Quantities are in SI units (m, m/s, N, s), angles in degrees, as in the time series.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Mapping
from dataclasses import dataclass

FLAGS = ("landed", "in_air", "armed", "disarmed", "reached")
QUANTITIES = (
    "time",
    "altitude",
    "north",
    "east",
    "down",
    "speed",
    "climb_rate",
    "position_error",
    "tension",
    "tilt_deg",
    "theta_max_deg",
)
_OPERATORS: dict[str, Callable[[float, float], bool]] = {
    "<=": operator.le,
    ">=": operator.ge,
    "==": operator.eq,
    "<": operator.lt,
    ">": operator.gt,
}


@dataclass(frozen=True)
class Clause:
    name: str  # a flag or a quantity
    op: str = ""  # "" for a flag
    value: float = math.nan

    def holds(self, observation: Mapping[str, float | bool]) -> bool:
        current = observation[self.name]
        if not self.op:
            return bool(current)
        number = float(current)
        return math.isfinite(number) and _OPERATORS[self.op](number, self.value)

    def __str__(self) -> str:
        return self.name if not self.op else f"{self.name} {self.op} {self.value:g}"


@dataclass(frozen=True)
class Condition:
    clauses: tuple[Clause, ...]

    def holds(self, observation: Mapping[str, float | bool]) -> bool:
        """True when every clause holds for the observation (a mapping with every flag and quantity)."""
        return all(c.holds(observation) for c in self.clauses)

    def __str__(self) -> str:
        return " and ".join(str(c) for c in self.clauses)


def parse(text: str) -> Condition:
    """The condition in `text`; ValueError says what is wrong and what is expected."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError("expected a condition such as 'landed' or 'altitude >= 4.5'")
    clauses = []
    for part in text.split(" and "):
        clauses.append(_clause(part.strip(), text))
    return Condition(tuple(clauses))


def _clause(part: str, whole: str) -> Clause:
    if part in FLAGS:
        return Clause(part)
    for symbol in ("<=", ">=", "==", "<", ">"):
        if symbol in part:
            name, _, number = part.partition(symbol)
            name, number = name.strip(), number.strip()
            if name not in QUANTITIES:
                raise ValueError(
                    f"unknown quantity {name!r} in {whole!r}; expected one of {list(QUANTITIES)}"
                )
            try:
                value = float(number)
            except ValueError:
                raise ValueError(f"expected a number after {symbol!r} in {whole!r}, got {number!r}") from None
            if not math.isfinite(value):
                raise ValueError(f"expected a finite number in {whole!r}")
            return Clause(name, symbol, value)
    raise ValueError(
        f"cannot read {part!r} in {whole!r}: expected a flag {list(FLAGS)} "
        f"or 'QUANTITY OP NUMBER' with QUANTITY in {list(QUANTITIES)}"
    )
