"""A scenario file with a mistake is refused before anything runs, with the file, line, key and what
was expected; a good one (from a file or built in code) becomes a checked Scenario."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from scenarios import Scenario, ScenarioError
from scenarios.loader import parse

ROOT = Path(__file__).resolve().parents[2]
LIBRARY = ROOT / "scenarios" / "library"

GOOD = """\
name = "ok"
mode = "direct"

[tether]
stiffness = 0.2

[[steps]]
action = "arm"

[[steps]]
action = "hold"
duration = 3.0
"""


def _error(text: str) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        parse(text, "broken.toml")
    return info.value


@pytest.mark.parametrize(
    ("text", "key", "line", "expected"),
    [
        (GOOD.replace("stiffness = 0.2", "stifness = 0.2"), "tether.stifness", 5, "did you mean 'stiffness'"),
        (
            GOOD.replace("duration = 3.0", "duration = -3.0"),
            "steps[1].duration",
            12,
            "expected a number >= 0",
        ),
        (GOOD.replace('action = "hold"', 'action = "hover_forever"'), "steps[1].action", 11, "unknown step"),
        (GOOD.replace("stiffness = 0.2", 'stiffness = "stiff"'), "tether.stiffness", 5, "expected a number"),
        (GOOD.replace('mode = "direct"', 'mode = "direct"\nseed = 1.5'), "seed", 3, "expected an integer"),
        (GOOD + "\n[params]\nMPC_XY_PP = 1.0\n", "params.MPC_XY_PP", 15, "unknown autopilot parameter"),
        (GOOD + "\n[params]\nMPC_XY_P = 99.0\n", "params.MPC_XY_P", 15, "out of range"),
        (
            GOOD + '\n[[criteria]]\nkind = "position_error"\nmax = 0.5\nwindwo = [0, 1]\n',
            "criteria[0].windwo",
            17,
            "unknown key",
        ),
        (
            GOOD + '\n[[steps]]\naction = "wait_until"\ncondition = "altitud > 2"\n',
            "steps[2].condition",
            16,
            "unknown quantity 'altitud'",
        ),
        (GOOD.replace('action = "arm"', 'action = "arm"\nspeed = 3'), "steps[0].speed", 9, "unknown key"),
    ],
)
def test_a_mistake_names_file_line_key_and_what_was_expected(
    text: str, key: str, line: int, expected: str
) -> None:
    error = _error(text)
    assert error.key == key
    assert error.line == line
    assert expected in error.message
    assert str(error).startswith(f"broken.toml:{line}: {key}: ")


def test_a_wrong_value_in_a_physics_section_is_checked_by_the_server_rules() -> None:
    error = _error(GOOD.replace("stiffness = 0.2", "stiffness = -1.0"))
    assert (error.key, error.line) == ("tether.stiffness", 5)
    assert ">= 0" in error.message


def test_mode_specific_mistakes_are_refused() -> None:
    hovering_sitl = (
        GOOD.replace('mode = "direct"', 'mode = "sitl"\npreset = "paper"')
        + '\n[initial]\nstate = "hovering"\nposition = [0.0, 0.0, -1.0]\n'
    )
    assert "needs mode 'direct'" in _error(hovering_sitl).message
    gps_direct = GOOD + '\n[[steps]]\naction = "fault"\nfault = "gps_loss"\n'
    assert "need mode 'sitl'" in _error(gps_direct).message
    assert _error(GOOD.replace('name = "ok"\n', "")).key == "name"
    personality_direct = GOOD.replace('mode = "direct"', 'mode = "direct"\npersonality = "ardupilot"')
    assert "personality needs mode 'sitl'" in _error(personality_direct).message
    unknown = _error(GOOD.replace('mode = "direct"', 'mode = "sitl"\npersonality = "apm"'))
    assert unknown.key == "personality" and "ardupilot" in unknown.message


def test_the_base_is_a_physics_section_and_follow_a_step() -> None:
    base = GOOD + '\n[base]\nkind = "truck"\nspeed = 4.0\n'
    assert parse(base, "truck.toml").sim_config().base.speed == 4.0
    wrong = _error(GOOD + '\n[base]\nkind = "boat"\n')
    assert wrong.key == "base.kind" and "truck" in wrong.message
    follow = GOOD + '\n[[steps]]\naction = "follow"\nup = 20.0\nduration = 5.0\n'
    step = parse(follow, "follow.toml").steps[-1]
    assert (step.args["north"], step.args["east"], step.args["up"]) == (0.0, 0.0, 20.0)
    missing = _error(GOOD + '\n[[steps]]\naction = "follow"\nduration = 5.0\n')
    assert missing.key == "steps[2].up" and "required" in missing.message
    assert parse(follow.replace('mode = "direct"', 'mode = "sitl"'), "f.toml").steps[-1].action == "follow"
    owned = _error(GOOD + '\n[ground_link]\nport = 5\n')
    assert owned.key == "ground_link" and "runner" in owned.message


def test_the_command_line_refuses_a_broken_file_and_runs_nothing(tmp_path: Path) -> None:
    broken = tmp_path / "broken.toml"
    broken.write_text(GOOD.replace("duration = 3.0", "duration = -3.0"))
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "scenarios.cli", "scenario", "run", str(broken), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 2
    assert f"{broken}:12: steps[1].duration: expected a number >= 0, got -3" in proc.stderr
    assert "nothing was run" in proc.stderr
    assert not out.exists()


def test_every_library_file_is_valid() -> None:
    files = sorted(LIBRARY.glob("*.toml"))
    names = {p.stem for p in files}
    assert {
        "hover",
        "paper_fig3",
        "paper_fig4",
        "paper_fig3_geometric",
        "paper_fig4_geometric",
        "wind_gust",
        "anchored_winch",
        "motor_failure",
        "tether_snag",
        "two_vehicles",
    } <= names
    for path in files:
        scenario = Scenario.load(path)
        assert scenario.name == path.stem
        singles = [v.scenario for v in scenario.vehicles] or [scenario]  # a fleet: each vehicle's own
        assert all(s.criteria for s in singles), f"{path.name} has no acceptance criteria"


def test_a_scenario_built_in_code_is_checked_the_same_way() -> None:
    data = {
        "name": "in_code",
        "mode": "direct",
        "preset": "paper",
        "tether": {"stiffness": 0.1},
        "initial": {"state": "hovering", "position": [0.0, 0.0, -1.0], "tether": "hanging"},
        "steps": [{"action": "hold", "duration": 1.0}],
    }
    scenario = Scenario.from_dict(data)
    assert scenario.sim_config().tether.stiffness == 0.1
    changed = scenario.with_values({"tether.damping": 0.3, "params.MPC_XY_P": 1.2})
    assert changed.sim_config().tether.damping == 0.3
    assert changed.autopilot_params()["MPC_XY_P"] == 1.2
    with pytest.raises(ScenarioError, match=r"tether\.damping: expected a number"):
        scenario.with_values({"tether.damping": "soft"})


def test_the_progress_line_gives_a_lower_bound_as_such_and_drops_it_once_passed(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The hover's holds sum to 30 s, but its take-off and landing take what they take: the line says
    `/ 30+ s` and stops showing a total the flight has passed (it once read `t = 45.1 / 30 s`)."""
    from scenarios.runner import StderrProgress, expected_length

    hover = Scenario.load(LIBRARY / "hover.toml")
    assert hover.duration is None and expected_length(hover) == 30.0
    line = StderrProgress("hover (sitl)", expected_length(hover), at_least=True)
    line(12.0)
    assert "t =   12.0 / 30+ s of simulation" in capsys.readouterr().err
    line.last = 0.0  # past the half-second refresh limit
    line(45.1)
    shown = capsys.readouterr().err
    assert "t =   45.1 s of simulation" in shown and "/ 30" not in shown
    fixed = StderrProgress("fixed", 20.0)  # a scenario with a duration stops there: an exact total
    fixed(15.0)
    assert "t =   15.0 / 20 s of simulation" in capsys.readouterr().err
