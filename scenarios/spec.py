"""What a scenario is: typed, checked data built from a TOML table (or in code), before anything runs.

One scenario = identity (name, description, seed, mode), overrides of the physics server's
configuration sections (checked by `sitl.config`, the one schema of vehicle, tether, environment,
sensors, rates and home), autopilot parameters by their PX4-style names (checked against the
autopilot's own table), the initial condition, a timeline of steps and the acceptance criteria.
Every check raises ScenarioError with the key path of the culprit and what was expected; the loader
adds the file and line. Pure: no file is read here (see scenarios/loader.py).
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from autopilot_bridge.face import PERSONALITIES
from autopilot_bridge.params import INT32, SPECS, ParamTable
from scenarios import conditions
from scenarios.errors import ScenarioError
from sitl import config as sim_config
from sitl import faults, fleet
from sitl.config import describe_value

MODES = ("sitl", "direct")
# Sections of the physics server's configuration a scenario may override, checked by sitl.config.
SIM_SECTIONS = ("home", "vehicle", "rotors", "tether", "winch", "base", "environment", "wind", "sensors",
                "rates")
SIM_SCALARS = ("preset", "vehicle_name")
# Sections the runner owns: a scenario may not set them, and is told why.
RUNNER_OWNED = {
    "start": "the start point comes from [initial]",
    "link": "the runner sets the simulator link (free ports, lockstep, --speed)",
    "zenoh": "the runner opens Zenoh on a free port",
    "log": "the runner writes everything into --out DIR",
    "ground_link": "the runner points the ground hardware's link at its ground station and the autopilot",
}
TOP_LEVEL = (
    "name",
    "description",
    "seed",
    "mode",
    "personality",
    "duration",
    "time_limit",
    "params",
    "initial",
    "steps",
    "criteria",
    "output",
    "claim",
    "vehicles",
    "spacing",
    *SIM_SCALARS,
    *SIM_SECTIONS,
)
# Keys of one [[vehicles]] table: what a vehicle of a fleet has of its own.
VEHICLE_KEYS = ("name", "offset", "initial", "params", "steps", "criteria")
PER_VEHICLE = ("initial", "steps", "criteria")  # with [[vehicles]], only inside them
INITIAL_STATES = ("landed", "hovering")
TETHER_SHAPES = ("hanging", "horizontal", "angles")
PARAM_SPECS = {spec.name: spec for spec in SPECS}
DEFAULT_TIMEOUT = 60.0  # s of simulation time for a step that waits for something


# ------------------------------------------------------------------------------------------ value checks
def number(
    value: Any, key: str, minimum: float | None = None, maximum: float | None = None, strict: bool = False
) -> float:
    """A finite number; `strict` makes the minimum exclusive."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(key, f"expected a number, got {describe_value(value)}")
    value = float(value)
    if not math.isfinite(value):
        raise ScenarioError(key, f"expected a finite number, got {value!r}")
    if minimum is not None and (value < minimum or (strict and value == minimum)):
        relation = ">" if strict else ">="
        raise ScenarioError(key, f"expected a number {relation} {minimum:g}, got {value:g}")
    if maximum is not None and value > maximum:
        raise ScenarioError(key, f"expected a number <= {maximum:g}, got {value:g}")
    return value


def integer(value: Any, key: str, minimum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(key, f"expected an integer, got {describe_value(value)}")
    if minimum is not None and value < minimum:
        raise ScenarioError(key, f"expected an integer >= {minimum}, got {value}")
    return value


def boolean(value: Any, key: str) -> bool:
    if not isinstance(value, bool):
        raise ScenarioError(key, f"expected true or false, got {describe_value(value)}")
    return value


def string(value: Any, key: str) -> str:
    if not isinstance(value, str):
        raise ScenarioError(key, f"expected a string, got {describe_value(value)}")
    return value


def choice(value: Any, key: str, options: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in options:
        hint = _suggest(value, options) if isinstance(value, str) else ""
        raise ScenarioError(key, f"expected one of {list(options)}, got {describe_value(value)}{hint}")
    return value


def vector(value: Any, key: str, length: int = 3) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != length:
        raise ScenarioError(key, f"expected an array of {length} numbers, got {describe_value(value)}")
    return tuple(number(item, f"{key}[{i}]") for i, item in enumerate(value))


def numbers(value: Any, key: str) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or not value:
        raise ScenarioError(key, f"expected a non-empty array of numbers, got {describe_value(value)}")
    return tuple(number(item, f"{key}[{i}]") for i, item in enumerate(value))


def table(value: Any, key: str) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise ScenarioError(key, f"expected a table, got {describe_value(value)}")
    return dict(value)


def _suggest(word: str, options: tuple[str, ...] | list[str]) -> str:
    close = difflib.get_close_matches(word, list(options), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def only_known(data: Mapping[str, Any], known: tuple[str, ...] | list[str], prefix: str) -> None:
    """Refuse the first key of `data` that is not in `known`, with the list of what is."""
    for key in data:
        if key not in known:
            raise ScenarioError(
                f"{prefix}{key}", f"unknown key{_suggest(key, known)}; expected one of {sorted(known)}"
            )


# ------------------------------------------------------------------------------------------ argument tables
# Each action or criterion: its keys -> (checker, required, default). A checker maps (value, key) -> value.
def _positive(value: Any, key: str) -> float:
    return number(value, key, 0.0, strict=True)


def _non_negative(value: Any, key: str) -> float:
    return number(value, key, 0.0)


def _fraction(value: Any, key: str) -> float:
    return number(value, key, 0.0, 1.0)


def _any_number(value: Any, key: str) -> float:
    return number(value, key)


def _node(value: Any, key: str) -> int:
    return integer(value, key, 1)


def _vec3(value: Any, key: str) -> tuple[float, ...]:
    return vector(value, key, 3)


def _condition(value: Any, key: str) -> conditions.Condition:
    if isinstance(value, conditions.Condition):
        return value
    try:
        return conditions.parse(string(value, key))
    except ValueError as exc:
        raise ScenarioError(key, str(exc)) from None


def _param_name(value: Any, key: str) -> str:
    name = string(value, key)
    if name not in PARAM_SPECS:
        raise ScenarioError(key, f"unknown autopilot parameter {name!r}{_suggest(name, list(PARAM_SPECS))}")
    return name


def _fault_kind(value: Any, key: str) -> str:
    return choice(value, key, tuple(k for k in faults.KINDS if k not in ("wind", "gust")))


def _statistic(value: Any, key: str) -> str:
    return choice(value, key, ("max", "rms"))


def _which_links(value: Any, key: str) -> str:
    return choice(value, key, ("all", "any"))


REQUIRED = object()

ACTIONS: dict[str, dict[str, tuple[Any, Any]]] = {
    "arm": {},
    "disarm": {"force": (boolean, False)},
    "takeoff": {"altitude": (_positive, REQUIRED), "wait": (boolean, True)},
    "hold": {"duration": (_non_negative, REQUIRED)},
    # Hold a place relative to the moving base ([base]): m north, east and up of its anchor.
    "follow": {"duration": (_non_negative, REQUIRED), "north": (_any_number, 0.0), "east": (_any_number, 0.0),
               "up": (_any_number, REQUIRED)},
    "wait": {"duration": (_non_negative, REQUIRED)},
    "goto": {
        "position": (_vec3, None),
        "offset": (_vec3, None),
        "speed": (_positive, None),
        "wait": (boolean, True),
    },
    "land": {},
    "wait_until": {"condition": (_condition, REQUIRED)},
    "set_wind": {"mean": (_vec3, REQUIRED)},
    "gust": {"amplitude": (_vec3, REQUIRED), "duration": (_positive, 2.0)},
    "fault": {
        "fault": (_fault_kind, REQUIRED),
        "motor": (_node, None),
        "factor": (_fraction, None),
        "duration": (_non_negative, None),
        "node": (_node, None),
    },
    "set_param": {"name": (_param_name, REQUIRED), "value": (_any_number, REQUIRED)},
}
# Actions that keep the timeline busy until something happens: they take a timeout.
WAITING_ACTIONS = ("takeoff", "goto", "wait_until")
STEP_COMMON = ("action", "at", "when", "timeout", "name")

WINDOW_KEYS = ("window", "last", "during")
CRITERIA: dict[str, dict[str, tuple[Any, Any]]] = {
    "position_error": {"max": (_positive, REQUIRED), "statistic": (_statistic, "max")},
    "altitude_error": {"max": (_positive, REQUIRED), "statistic": (_statistic, "max")},
    "links_settled": {"within": (_non_negative, REQUIRED), "band_deg": (_positive, 2.0)},
    "links_not_settled": {"min_range_deg": (_positive, REQUIRED), "links": (_which_links, "all")},
    "links_steady": {"max_range_deg": (_positive, REQUIRED)},
    "peak_tension": {"max": (_positive, REQUIRED)},
    "landed_disarmed": {},
    "min_altitude": {"min": (_any_number, REQUIRED)},
    "max_tilt": {"max_deg": (_positive, REQUIRED)},
    "min_tension": {"min": (_any_number, REQUIRED)},
    "max_slack": {"max": (_positive, REQUIRED)},
    "min_tether_length": {"min": (_positive, REQUIRED)},
    "min_base_travel": {"min": (_positive, REQUIRED)},
    "min_base_heave": {"min": (_positive, REQUIRED)},
}
CRITERION_COMMON = ("kind", "name", *WINDOW_KEYS)


def _arguments(
    data: Mapping[str, Any], spec: dict[str, tuple[Any, Any]], common: tuple[str, ...], prefix: str
) -> dict[str, Any]:
    only_known(data, [*common, *spec], prefix)
    out: dict[str, Any] = {}
    for key, (check, default) in spec.items():
        if key in data:
            out[key] = check(data[key], f"{prefix}{key}")
        elif default is REQUIRED:
            raise ScenarioError(f"{prefix}{key}", "missing: this key is required here")
        elif default is not None:
            out[key] = default
    return out


# ------------------------------------------------------------------------------------------ the pieces
@dataclass(frozen=True)
class Initial:
    """Where the vehicle starts. NED metres; `position` of a landed vehicle uses only north and east."""

    state: str = "landed"  # "landed" on its gear (tether laid on the ground) or "hovering" in the air
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tether: str = "hanging"  # hovering only: "hanging", "horizontal" (the paper's) or "angles"
    heading_deg: float = 0.0  # direction of horizontal links, from north toward east
    polar_deg: tuple[float, ...] = ()  # "angles": each link's angle from straight down
    azimuth_deg: tuple[float, ...] = ()  # "angles": each link's direction from north toward east
    yaw_deg: float = 0.0

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], prefix: str = "initial.") -> Initial:
        data = table(data, prefix.rstrip("."))
        only_known(data, [f.name for f in cls.__dataclass_fields__.values()], prefix)
        state = choice(data.get("state", "landed"), f"{prefix}state", INITIAL_STATES)
        out = cls(
            state=state,
            position=vector(data.get("position", [0.0, 0.0, 0.0]), f"{prefix}position"),
            tether=choice(data.get("tether", "hanging"), f"{prefix}tether", TETHER_SHAPES),
            heading_deg=number(data.get("heading_deg", 0.0), f"{prefix}heading_deg"),
            polar_deg=numbers(data["polar_deg"], f"{prefix}polar_deg") if "polar_deg" in data else (),
            azimuth_deg=numbers(data["azimuth_deg"], f"{prefix}azimuth_deg") if "azimuth_deg" in data else (),
            yaw_deg=number(data.get("yaw_deg", 0.0), f"{prefix}yaw_deg"),
        )
        if out.state == "hovering" and out.position[2] >= 0.0:
            raise ScenarioError(
                f"{prefix}position",
                f"a hovering start needs the vehicle above the ground "
                f"(down < 0 in NED), got {list(out.position)}",
            )
        if out.tether == "angles":
            if not out.polar_deg:
                raise ScenarioError(f"{prefix}polar_deg", "missing: tether = 'angles' needs polar_deg")
            if out.azimuth_deg and len(out.azimuth_deg) != len(out.polar_deg):
                raise ScenarioError(
                    f"{prefix}azimuth_deg",
                    f"expected {len(out.polar_deg)} values, one per "
                    f"link like polar_deg, got {len(out.azimuth_deg)}",
                )
        elif "polar_deg" in data or "azimuth_deg" in data:
            key = "polar_deg" if "polar_deg" in data else "azimuth_deg"
            raise ScenarioError(f"{prefix}{key}", "only used with tether = 'angles'")
        return out


@dataclass(frozen=True)
class Step:
    """One entry of the timeline: an action, started at a time, when a condition holds, or right away."""

    action: str
    args: Mapping[str, Any] = field(default_factory=dict)
    at: float | None = None  # s of simulation time: not before then
    when: conditions.Condition | None = None  # not before this holds
    timeout: float = DEFAULT_TIMEOUT  # s the step may wait (for `when` or for what it waits for)
    name: str = ""

    def __post_init__(self) -> None:
        """A step built in code gets the file's checks (and its defaults filled in)."""
        if self.action not in ACTIONS:
            raise ScenarioError(
                "step.action", f"unknown step {self.action!r}; expected one of {list(ACTIONS)}"
            )
        object.__setattr__(self, "args", _arguments(dict(self.args), ACTIONS[self.action], (), "step."))
        if isinstance(self.when, str):
            object.__setattr__(self, "when", _condition(self.when, "step.when"))
        number(self.timeout, "step.timeout", 0.0, strict=True)
        if self.at is not None:
            number(self.at, "step.at", 0.0)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], prefix: str) -> Step:
        data = table(data, prefix.rstrip("."))
        if "action" not in data:
            raise ScenarioError(
                f"{prefix}action", f"missing: every step needs an action, one of {list(ACTIONS)}"
            )
        action = data["action"]
        if not isinstance(action, str) or action not in ACTIONS:
            raise ScenarioError(
                f"{prefix}action",
                f"unknown step {action!r}"
                f"{_suggest(action, list(ACTIONS)) if isinstance(action, str) else ''}; "
                f"expected one of {list(ACTIONS)}",
            )
        args = _arguments(data, ACTIONS[action], STEP_COMMON, prefix)
        at = number(data["at"], f"{prefix}at", 0.0) if "at" in data else None
        when = _condition(data["when"], f"{prefix}when") if "when" in data else None
        if at is not None and when is not None:
            raise ScenarioError(f"{prefix}when", "a step takes either `at` or `when`, not both")
        timeout = _positive(data["timeout"], f"{prefix}timeout") if "timeout" in data else DEFAULT_TIMEOUT
        step = cls(action, args, at, when, timeout, string(data.get("name", ""), f"{prefix}name"))
        step.check(prefix)
        return step

    def check(self, prefix: str = "step.") -> None:
        """Relations between the arguments that no single key can express."""
        a = self.args
        if self.action == "goto" and (("position" in a) == ("offset" in a)):
            raise ScenarioError(f"{prefix}position", "goto needs exactly one of `position` (NED) or `offset`")
        if self.action == "fault":
            kind = a["fault"]
            allowed = {"motor": {"motor", "factor"}, "gps_loss": {"duration"}, "tether_snag": {"node"}}.get(
                kind, set()
            )
            for key in ("motor", "factor", "duration", "node"):
                if key in a and key not in allowed:
                    raise ScenarioError(
                        f"{prefix}{key}",
                        f"not used by fault {kind!r}"
                        f"{'; it takes ' + str(sorted(allowed)) if allowed else ''}",
                    )
            if kind == "motor" and "motor" not in a:
                raise ScenarioError(
                    f"{prefix}motor", "missing: fault 'motor' needs the motor number (1..k, PX4 order)"
                )

    def fault_command(self) -> faults.Command:
        """The physics server's command for a fault, wind or gust step (sitl.faults, one schema)."""
        a = self.args
        if self.action == "set_wind":
            return faults.WindChange(tuple(a["mean"]))
        if self.action == "gust":
            return faults.WindGust(tuple(a["amplitude"]), a["duration"])
        kind = a["fault"]
        if kind == "motor":
            return faults.MotorFailure(a["motor"], a.get("factor", 0.0))
        if kind == "gps_loss":
            return faults.GpsLoss(a.get("duration"))
        if kind == "gps_restore":
            return faults.GpsRestore()
        if kind == "tether_snag":
            return faults.TetherSnag(a.get("node"))
        return faults.TetherBreak()

    def describe(self) -> str:
        args = ", ".join(f"{k}={v}" for k, v in self.args.items())
        trigger = f" at t={self.at:g} s" if self.at is not None else f" when {self.when}" if self.when else ""
        return f"{self.name or self.action}({args}){trigger}"


@dataclass(frozen=True)
class Criterion:
    """One acceptance check over a window of the time series (the whole run when no window is given)."""

    kind: str
    args: Mapping[str, Any] = field(default_factory=dict)
    name: str = ""
    window: tuple[float, float] | None = None  # [start, end] s of simulation time
    last: float | None = None  # the last `last` seconds of the run
    during: str | None = None  # the time a named step was active

    def __post_init__(self) -> None:
        """A criterion built in code gets the file's checks (and its defaults filled in)."""
        if self.kind not in CRITERIA:
            raise ScenarioError("criterion.kind", f"expected one of {list(CRITERIA)}, got {self.kind!r}")
        object.__setattr__(self, "args", _arguments(dict(self.args), CRITERIA[self.kind], (), "criterion."))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], prefix: str) -> Criterion:
        data = table(data, prefix.rstrip("."))
        if "kind" not in data:
            raise ScenarioError(
                f"{prefix}kind", f"missing: every criterion needs a kind, one of {list(CRITERIA)}"
            )
        kind = choice(data["kind"], f"{prefix}kind", tuple(CRITERIA))
        args = _arguments(data, CRITERIA[kind], CRITERION_COMMON, prefix)
        given = [k for k in WINDOW_KEYS if k in data]
        if len(given) > 1:
            raise ScenarioError(f"{prefix}{given[1]}", f"give at most one of {list(WINDOW_KEYS)}")
        window = None
        if "window" in data:
            start, end = vector(data["window"], f"{prefix}window", 2)
            if not 0.0 <= start < end:
                raise ScenarioError(
                    f"{prefix}window", f"expected [start, end] with 0 <= start < end, got {[start, end]}"
                )
            window = (start, end)
        last = _positive(data["last"], f"{prefix}last") if "last" in data else None
        during = string(data["during"], f"{prefix}during") if "during" in data else None
        return cls(kind, args, string(data.get("name", ""), f"{prefix}name"), window, last, during)


@dataclass(frozen=True)
class Output:
    """What the runner writes besides the time series and the summary."""

    sample_hz: float = 0.0  # rows per second of simulated time; 0: 125 (the physics server's truth rate)
    plots: bool = True
    snapshots: int = 6  # tether shapes drawn in the snapshot plot
    mcap: bool = True  # flight.mcap for Foxglove: a tenth to a fifth of a short run's wall time

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], prefix: str = "output.") -> Output:
        data = table(data, prefix.rstrip("."))
        only_known(data, ["sample_hz", "plots", "snapshots", "mcap"], prefix)
        sample_hz = number(data.get("sample_hz", 0.0), f"{prefix}sample_hz", 0.0)
        if 0.0 < sample_hz < 100.0:
            raise ScenarioError(f"{prefix}sample_hz", f"expected 0 (125 Hz) or >= 100 Hz, got {sample_hz:g}")
        return cls(
            sample_hz,
            boolean(data.get("plots", True), f"{prefix}plots"),
            integer(data.get("snapshots", 6), f"{prefix}snapshots", 0),
            boolean(data.get("mcap", True), f"{prefix}mcap"),
        )


@dataclass(frozen=True)
class Claim:
    """A published statement the scenario checks, quoted in the report beside our figure."""

    source: str  # e.g. "de Castro et al., Figure 3"
    text: str  # the quotation

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], prefix: str = "claim.") -> Claim:
        data = table(data, prefix.rstrip("."))
        only_known(data, ["source", "text"], prefix)
        for key in ("source", "text"):
            if key not in data:
                raise ScenarioError(f"{prefix}{key}", "missing: a claim needs a source and a text")
        return cls(string(data["source"], f"{prefix}source"), string(data["text"], f"{prefix}text"))


# ------------------------------------------------------------------------------------------ fleets
@dataclass(frozen=True)
class FleetVehicle:
    """One vehicle of a fleet scenario: its Zenoh name, where its home is, and its own scenario."""

    name: str
    offset: tuple[float, float]  # (north, east) m of its home from the scenario's [home]
    scenario: Scenario  # the shared sections with this vehicle's initial, params, steps and criteria


def _fleet(data: Mapping[str, Any], source: str) -> tuple[FleetVehicle, ...]:
    """The [[vehicles]] tables, each checked as a scenario of its own (errors keep their vehicles[i]. path).

    PX4 numbering: vehicle i is instance i, named drone{i+1} unless it says otherwise, its home
    `spacing` m (default 5) east of the previous one unless it gives an `offset`.
    """
    raw = data["vehicles"]
    if not isinstance(raw, list) or not raw:
        raise ScenarioError("vehicles", f"expected a non-empty array of tables ([[vehicles]]), got "
                                        f"{describe_value(raw)}")
    if len(raw) > 250:
        raise ScenarioError("vehicles", f"expected at most 250 vehicles (MAVLink system ids), got {len(raw)}")
    spacing = number(data.get("spacing", 5.0), "spacing")
    shared = {k: copy.deepcopy(v) for k, v in data.items() if k not in ("vehicles", "spacing", "params")}
    shared_params = table(data.get("params", {}), "params")
    out: list[FleetVehicle] = []
    for i, entry in enumerate(raw):
        prefix = f"vehicles[{i}]."
        entry = table(entry, prefix.rstrip("."))
        only_known(entry, VEHICLE_KEYS, prefix)
        name = string(entry.get("name", f"drone{i + 1}"), f"{prefix}name")
        if not name or not all(c.isalnum() or c in "-_" for c in name):
            raise ScenarioError(f"{prefix}name", f"expected letters, digits, '-' or '_' (a Zenoh key chunk), "
                                                 f"got {name!r}")
        if name in (v.name for v in out):
            raise ScenarioError(f"{prefix}name", f"vehicle names must be unique, {name!r} is taken")
        north, east = vector(entry.get("offset", [0.0, i * spacing]), f"{prefix}offset", 2)
        own = {**shared, "name": f"{data['name']} {name}", "vehicle_name": name,
               "params": {**shared_params, "MAV_SYS_ID": i + 1,  # as PX4 numbers instance i
                          **table(entry.get("params", {}), f"{prefix}params")}}
        own.update({k: copy.deepcopy(entry[k]) for k in PER_VEHICLE if k in entry})
        try:
            single = Scenario._from_dict(own, source)
            single = dataclasses.replace(single, placement=(north, east, i))
        except ScenarioError as exc:
            key = f"{prefix}{exc.key}" if exc.key else prefix.rstrip(".")
            raise ScenarioError(key, exc.message) from None
        out.append(FleetVehicle(name, (north, east), single))
    return tuple(out)


# ------------------------------------------------------------------------------------------ the scenario
@dataclass(frozen=True)
class Scenario:
    """A checked scenario. Build it with `Scenario.load(path)`, `Scenario.from_dict(data)`, or directly.

    `sim` holds the overrides of the physics server's configuration (sections of sitl.config, plus
    `preset` and `vehicle_name`); `params` autopilot parameters by name. `data` keeps the table it
    was built from, so `with_values` (sweeps) can change one key and check everything again.
    """

    name: str
    description: str = ""
    seed: int = 0
    mode: str = "sitl"
    personality: str = "px4"  # the autopilot's MAVLink face in sitl mode (docs/autopilot.md)
    duration: float | None = None  # s: run exactly this long; None: until the timeline is done
    time_limit: float = 600.0  # s of simulation time after which a run is stopped as failed
    sim: Mapping[str, Any] = field(default_factory=dict)
    params: Mapping[str, float] = field(default_factory=dict)
    initial: Initial = field(default_factory=Initial)
    steps: tuple[Step, ...] = ()
    criteria: tuple[Criterion, ...] = ()
    output: Output = field(default_factory=Output)
    claim: Claim | None = None
    source: str = "<scenario>"
    data: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)
    # A fleet: each vehicle its own single-vehicle scenario (empty: this scenario is one vehicle).
    vehicles: tuple[FleetVehicle, ...] = ()
    # Where this vehicle stands in a fleet: (north m, east m) of its home from [home], and its instance.
    placement: tuple[float, float, int] = (0.0, 0.0, 0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "steps", tuple(self.steps))
        object.__setattr__(self, "criteria", tuple(self.criteria))
        try:
            self._check()
        except ScenarioError as exc:
            raise exc.located(self.source, exc.line) from None

    # ---- construction ----------------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "<dict>") -> Scenario:
        """A scenario from a TOML-shaped mapping; ScenarioError (with the key path) if anything is wrong."""
        try:
            return cls._from_dict(data, source)
        except ScenarioError as exc:
            raise exc.located(source, None) from None

    @classmethod
    def _from_dict(cls, data: Mapping[str, Any], source: str) -> Scenario:
        data = table(data, "")
        for key in data:
            if key in RUNNER_OWNED:
                raise ScenarioError(key, f"not settable in a scenario: {RUNNER_OWNED[key]}")
        only_known(data, TOP_LEVEL, "")
        if "name" not in data:
            raise ScenarioError("name", "missing: every scenario needs a name")
        sim = {k: copy.deepcopy(data[k]) for k in (*SIM_SCALARS, *SIM_SECTIONS) if k in data}
        params = table(data.get("params", {}), "params")
        steps_raw = data.get("steps", [])
        if not isinstance(steps_raw, list):
            raise ScenarioError(
                "steps", f"expected an array of tables ([[steps]]), got {describe_value(steps_raw)}"
            )
        criteria_raw = data.get("criteria", [])
        if not isinstance(criteria_raw, list):
            raise ScenarioError(
                "criteria", f"expected an array of tables ([[criteria]]), got {describe_value(criteria_raw)}"
            )
        if "vehicles" in data:
            for key in PER_VEHICLE:
                if key in data:
                    raise ScenarioError(
                        key, f"with [[vehicles]] each vehicle has its own {key}: move it into its "
                        "[[vehicles]] table",
                    )
        elif "spacing" in data:
            raise ScenarioError("spacing", "only used with [[vehicles]]")
        scenario = cls(
            name=string(data["name"], "name"),
            description=string(data.get("description", ""), "description"),
            seed=integer(data.get("seed", 0), "seed", 0),
            mode=choice(data.get("mode", "sitl"), "mode", MODES),
            personality=choice(data.get("personality", "px4"), "personality", PERSONALITIES),
            duration=_positive(data["duration"], "duration") if "duration" in data else None,
            time_limit=_positive(data.get("time_limit", 600.0), "time_limit"),
            sim=sim,
            params={str(k): v for k, v in params.items()},
            initial=Initial.from_dict(data.get("initial", {})),
            steps=tuple(Step.from_dict(s, f"steps[{i}].") for i, s in enumerate(steps_raw)),
            criteria=tuple(Criterion.from_dict(c, f"criteria[{i}].") for i, c in enumerate(criteria_raw)),
            output=Output.from_dict(data.get("output", {})),
            claim=Claim.from_dict(data["claim"]) if "claim" in data else None,
            source=source,
            data=copy.deepcopy(dict(data)),
        )
        if "vehicles" not in data:
            return scenario
        if scenario.mode != "sitl":
            raise ScenarioError("mode", "several vehicles ([[vehicles]]) fly in mode 'sitl' only")
        return dataclasses.replace(scenario, vehicles=_fleet(data, source))

    @classmethod
    def load(cls, path: Any) -> Scenario:
        """Read and check a scenario file (ScenarioError names the file, line and key)."""
        from scenarios.loader import load  # the loader does the file I/O

        return load(path)

    def with_values(self, values: Mapping[str, Any], mode: str | None = None) -> Scenario:
        """A copy with dotted keys set (`tether.stiffness`, `params.MPC_XY_P`, `seed`), checked again."""
        data = copy.deepcopy(dict(self.data)) if self.data else self._as_data()
        for dotted, value in values.items():
            parts = dotted.split(".")
            node = data
            for part in parts[:-1]:
                node = node.setdefault(part, {})
                if not isinstance(node, dict):
                    raise ScenarioError(dotted, f"{part!r} is not a table")
            node[parts[-1]] = value
        if mode is not None:
            data["mode"] = mode
        return Scenario.from_dict(data, self.source)

    def _as_data(self) -> dict[str, Any]:
        raise ScenarioError(
            "", "with_values needs a scenario built from a table (Scenario.from_dict or load)"
        )

    # ---- checks across sections ------------------------------------------------------------
    def _check(self) -> None:
        if not self.name.strip():
            raise ScenarioError("name", "expected a non-empty string")
        if self.vehicles and self.mode != "sitl":
            raise ScenarioError("mode", "several vehicles ([[vehicles]]) fly in mode 'sitl' only")
        self.sim_config()  # the physics sections, by the physics server's own rules
        self.autopilot_params()
        names = [s.name for s in self.steps if s.name]
        for i, step in enumerate(self.steps):
            step.check(f"steps[{i}].")
            if (
                self.mode == "direct"
                and step.action == "fault"
                and step.args["fault"] in ("gps_loss", "gps_restore")
            ):
                raise ScenarioError(
                    f"steps[{i}].fault",
                    "GPS faults need mode 'sitl': direct mode feeds the "
                    "controller the true state, there is no GPS to lose",
                )
        duplicates = {n for n in names if names.count(n) > 1}
        if duplicates:
            raise ScenarioError("steps", f"step names must be unique, repeated: {sorted(duplicates)}")
        for i, criterion in enumerate(self.criteria):
            if criterion.during is not None and criterion.during not in names:
                raise ScenarioError(
                    f"criteria[{i}].during", f"no step is named {criterion.during!r}; named steps: {names}"
                )
        if self.personality != "px4" and self.mode != "sitl":
            raise ScenarioError(
                "personality", "a personality needs mode 'sitl': direct mode has no autopilot to talk to"
            )
        if self.initial.state == "hovering":
            if self.mode == "sitl":
                raise ScenarioError(
                    "initial.state",
                    "a hovering start needs mode 'direct': the sitl stack starts "
                    "landed and disarmed, as a real vehicle does",
                )
            if self.sim_config().tether.anchored:
                raise ScenarioError(
                    "initial.state", "a hovering start needs a free tether end (tether.anchored = false)"
                )
        links = self.sim_config().tether.links
        if self.initial.tether == "angles" and len(self.initial.polar_deg) != links:
            raise ScenarioError(
                "initial.polar_deg",
                f"expected {links} values (tether.links), got {len(self.initial.polar_deg)}",
            )
        sensor_hz = self.sim_config().rates.sensor_hz
        if self.output.sample_hz > sensor_hz:
            raise ScenarioError(
                "output.sample_hz",
                f"expected at most rates.sensor_hz ({sensor_hz} Hz), got {self.output.sample_hz:g}",
            )
        frame = self.sim_config().vehicle.frame
        if frame != "quad_x":
            raise ScenarioError(
                "vehicle.frame", f"the autopilot flies a quad-X only (its mixer), got {frame!r}"
            )
        for i, step in enumerate(self.steps):
            if step.action == "fault" and step.args["fault"] == "motor" and step.args["motor"] > 4:
                raise ScenarioError(
                    f"steps[{i}].motor", f"a quad-X has motors 1..4, got {step.args['motor']}"
                )

    def sim_config(self) -> sim_config.SimConfig:
        """The physics server's configuration for this scenario (sitl.config's checks, key paths kept)."""
        cached = self.__dict__.get("_config")
        if cached is None:
            cached = self._build_sim_config()
            object.__setattr__(self, "_config", cached)
        return cached

    def _build_sim_config(self) -> sim_config.SimConfig:
        data = copy.deepcopy(dict(self.sim))
        data["seed"] = self.seed
        start = {
            "north_m": float(self.initial.position[0]),
            "east_m": float(self.initial.position[1]),
            "yaw_deg": float(self.initial.yaw_deg),
        }
        data["start"] = start
        if isinstance(data.get("tether"), dict) and "layout" in data["tether"]:
            raise ScenarioError("tether.layout", "set the initial tether shape in [initial] instead")
        try:
            config = sim_config.from_dict(data, "scenario")
            north, east, instance = self.placement
            if (north, east, instance) != (0.0, 0.0, 0):
                config = fleet.place(config, north, east, instance)
            return config
        except sim_config.ConfigError as exc:
            text = str(exc)
            prefix = f"{exc.source}: {exc.key}: " if exc.key else f"{exc.source}: "
            message = text[len(prefix) :] if text.startswith(prefix) else text
            if message.startswith("unknown key") and exc.key:
                section = exc.key.rpartition(".")[0]
                known = [f.name for f in dataclasses.fields(_section(sim_config.SimConfig(), section))]
                message = (
                    f"unknown key{_suggest(exc.key.rpartition('.')[2], known)}"
                    + message[len("unknown key") :]
                )
            raise ScenarioError(exc.key, message) from None

    def autopilot_params(self) -> ParamTable:
        """The autopilot's table: airframe values follow the simulated vehicle, then come [params]."""
        config = self.sim_config()
        table_ = ParamTable()
        for name, value in airframe_params(config).items():
            table_.set(name, value)  # a value out of the autopilot's range keeps its default
        pending = []
        for name, value in self.params.items():
            key = f"params.{name}"
            spec = PARAM_SPECS.get(name)
            if spec is None:
                raise ScenarioError(key, f"unknown autopilot parameter{_suggest(name, list(PARAM_SPECS))}")
            value = number(value, key)
            if spec.kind == INT32 and value != int(value):
                raise ScenarioError(key, f"expected an integer (INT32 parameter), got {value:g}")
            reason = spec.check(value)
            if reason:
                raise ScenarioError(key, f"{reason} ({spec.unit or 'no unit'}: {spec.description})")
            pending.append((name, value))
        # Relations between parameters may need an order (raise a maximum before a minimum): retry.
        for _ in range(len(pending) + 1):
            refused = [(n, v, table_.set(n, v)) for n, v in pending]
            pending = [(n, v) for n, v, reason in refused if reason]
            if not pending:
                break
        if pending:
            name, value = pending[0]
            raise ScenarioError(f"params.{name}", table_.set(name, value) or "refused")
        return table_


def _section(config: Any, dotted: str) -> Any:
    for part in filter(None, dotted.split(".")):
        config = getattr(config, part)
    return config


def airframe_params(config: sim_config.SimConfig) -> dict[str, float]:
    """Autopilot parameters that describe the airframe, taken from the simulated vehicle.

    A real airframe is configured for its mass, inertia and motors; so is the scenario's autopilot,
    unless the scenario's [params] says otherwise (to study a mis-configured vehicle, for example).
    """
    v, r, t = config.vehicle, config.rotors, config.tether
    out = {
        "VEH_MASS": v.mass,
        "VEH_IXX": v.inertia[0],
        "VEH_IYY": v.inertia[1],
        "VEH_IZZ": v.inertia[2],
        "VEH_ARM_LEN": v.arm_length,
        "VEH_GRAVITY": min(max(config.environment.gravity, 9.7), 9.9),
        "MOT_THRUST_MAX": r.max_thrust,
        "MOT_TORQUE_COEF": r.torque_coefficient,
        "MOT_TIME_CONST": r.time_constant,
        "TET_MASS": t.links * t.node_mass,
    }
    if t.links and t.links * t.link_length > PARAM_SPECS["TET_REACH_MARGIN"].default + 0.5:
        out["TET_LENGTH"] = t.links * t.link_length
    if config.winch.enabled:  # the reach is the drum's cable; the weight at the start is what is out
        out["TET_LENGTH"] = config.winch.max_length
        out["TET_MASS"] = config.winch.linear_density * config.winch.initial_length
        # Climb and descend no faster than the drum can pay out and reel in.
        for name in ("MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_TKO_SPEED", "MPC_LAND_SPEED"):
            out[name] = min(PARAM_SPECS[name].default, config.winch.max_speed)
        out["TET_WINCH_SPD"] = config.winch.max_speed  # the sitl autopilot's own limit, whatever MPC_* say
    if config.base.moving:  # the anchor rides the base, whose FOLLOW_TARGET reports the anchor itself
        out.update({"TET_ANCHOR_MODE": 1, "TET_ANCHOR_N": 0.0, "TET_ANCHOR_E": 0.0, "TET_ANCHOR_ALT": 0.0})
    return out
