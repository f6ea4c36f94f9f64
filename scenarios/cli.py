"""The `tethersim` command: one entry point that hands each subcommand to the package that owns it.

Subcommands are imported lazily so that `tethersim autopilot` never imports the physics, and a
missing optional extra only breaks the subcommand that needs it.
"""

from __future__ import annotations

import importlib
import sys

# subcommand -> ("module:function", one-line help). Each function takes the remaining argv.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("sitl.server_main:main", "run the physics server (PX4 simulator protocol on TCP 4560)"),
    "autopilot": ("autopilot_bridge.main:main", "run the PD autopilot (connects to the physics server)"),
    "up": ("scenarios.launcher:main", "start the whole stack: physics server, autopilot, telemetry"),
    "telemetry": ("sitl.telemetry.cli:main", "list, echo, hz and record Zenoh telemetry"),
    "dashboard": ("sitl.telemetry.dashboard:main", "serve the live web dashboard fed by Zenoh"),
    "scenario": ("scenarios.runner_cli:main", "run scripted scenarios and sweeps"),
}


def _usage() -> str:
    lines = ["usage: tethersim <command> [options]", "", "commands:"]
    for name, (_, text) in SUBCOMMANDS.items():
        lines.append(f"  {name:<10} {text}")
    lines.append("")
    lines.append("`tethersim <command> --help` for the options of one command.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(_usage())
        return 0
    name, rest = args[0], args[1:]
    if name not in SUBCOMMANDS:
        print(f"tethersim: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    target, _ = SUBCOMMANDS[name]
    module_name, func_name = target.split(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        print(f"tethersim {name}: not available yet ({exc})", file=sys.stderr)
        return 2
    result = getattr(module, func_name)(rest)
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
