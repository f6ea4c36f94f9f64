"""Launching the stack, scripted hover scenarios, reports and sweeps."""

# The names are imported on first use (PEP 562): `tethersim` is scenarios.cli, and a subcommand such
# as `tethersim autopilot` must not pay for (or depend on) the scenario machinery.
_EXPORTS = {
    "Scenario": "scenarios.spec",
    "Step": "scenarios.spec",
    "Criterion": "scenarios.spec",
    "Initial": "scenarios.spec",
    "Output": "scenarios.spec",
    "ScenarioError": "scenarios.errors",
    "run": "scenarios.runner",
    "Result": "scenarios.runner",
    "FleetResult": "scenarios.runner",
    "FleetVehicle": "scenarios.spec",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> object:
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'scenarios' has no attribute {name!r}")
