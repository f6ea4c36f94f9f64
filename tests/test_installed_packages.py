"""The installed project works outside its checkout, as `tethersim` run from any directory does.

Python puts the current directory on the path for `python -m`, which every other test uses from the
checkout: a package left out of pyproject.toml's package list imports there and nowhere else (so it
was with mavlink_wire, and `tethersim up` run from another directory stopped at the server's start).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = sorted(p.parent.name for p in ROOT.glob("*/__init__.py") if p.parent.name != "tests")


def test_the_checkout_has_the_packages_this_test_expects():
    assert {"autopilot_bridge", "mavlink_wire", "scenarios", "sitl", "vehicle_model"} <= set(PACKAGES)


def test_every_package_imports_from_outside_the_checkout(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    code = "import importlib, sys\nfor n in sys.argv[1:]:\n    print(importlib.import_module(n).__file__)"
    result = subprocess.run([sys.executable, "-c", code, *PACKAGES], cwd=tmp_path, env=env,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    files = result.stdout.split()
    assert [Path(f).parent.name for f in files] == PACKAGES
    assert all(Path(f).resolve().is_relative_to(ROOT) for f in files)  # this checkout's, installed editable

