"""The parameter table: invariant, typed, ranged; a refused value changes nothing."""

import math
import struct

import pytest

from autopilot_bridge.params import INT32, SPECS, ParamTable


def test_defaults_are_valid_and_names_fit_mavlink():
    table = ParamTable()
    assert len(table) == len(SPECS) > 50
    for i, spec in enumerate(table.specs):
        assert len(spec.name) <= 16
        assert table.value_at(i) == spec.default
        assert spec.check(spec.default) is None


@pytest.mark.parametrize(
    "name, value",
    [
        ("MPC_XY_P", -1.0),
        ("MPC_XY_P", 99.0),
        ("MPC_XY_P", math.nan),
        ("NAV_DLL_ACT", 7),
        ("NAV_DLL_ACT", 1.5),
        ("COM_OBL_RC_ACT", 1),
        ("MIS_TAKEOFF_ALT", math.inf),
    ],
)
def test_invalid_values_are_refused_and_the_old_value_stays(name, value):
    table = ParamTable()
    before, version = table[name], table.version
    reason = table.set(name, value)
    assert reason and name in reason
    assert table[name] == before
    assert table.version == version


def test_relations_between_parameters_are_kept():
    table = ParamTable()
    assert table.set("MPC_THR_MIN", 0.45) is None
    assert "MPC_THR_MAX" in table.set("MPC_THR_MAX", 0.44)
    assert table["MPC_THR_MAX"] == 0.9
    assert "lift" in table.set("VEH_MASS", 10.0)  # 10 kg cannot hover on 4 x 12 N at 90 %


def test_accepted_change_bumps_the_version():
    table = ParamTable()
    assert table.set("MIS_TAKEOFF_ALT", 5.0) is None
    assert table["MIS_TAKEOFF_ALT"] == 5.0 and table.version == 1


def test_unknown_parameter():
    assert "unknown" in ParamTable().set("NO_SUCH_PARAM", 1.0)
    assert ParamTable().index("NO_SUCH_PARAM") == -1


def test_int32_values_travel_bytewise_in_the_float_field():
    table = ParamTable()
    assert table.set("NAV_DLL_ACT", 2) is None
    i = table.index("NAV_DLL_ACT")
    assert table.specs[i].kind == INT32
    wire = table.wire_value(i)
    assert struct.unpack("<i", struct.pack("<f", wire))[0] == 2
    assert table.from_wire("NAV_DLL_ACT", wire) == 2.0
    assert table.from_wire("MPC_XY_P", 1.25) == 1.25


def test_tether_reach():
    table = ParamTable()
    assert table.tether_reach() == pytest.approx(table["TET_LENGTH"] - table["TET_REACH_MARGIN"])


def test_every_parameter_is_documented():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "autopilot.md").read_text()
    missing = [s.name for s in SPECS if f"| `{s.name}` |" not in doc]
    assert not missing


def test_the_autopilot_imports_nothing_of_the_simulator():
    import subprocess
    import sys

    code = (
        "import sys, autopilot_bridge.main; "
        "bad = [m for m in sys.modules if m.split('.')[0] in ('sitl', 'vehicle_model', 'scenarios')]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr
