"""Configuration: presets, TOML over defaults, --print-config round trip, and errors that say where."""

from __future__ import annotations

import subprocess
import sys

import pytest
import tomllib

from sitl import config
from sitl.config import ConfigError, SimConfig


def test_defaults_are_the_field_drone():
    c = config.load()
    assert c == SimConfig()
    t = c.tether
    assert (t.links, t.link_length, t.node_mass) == (20, 0.5, 0.015)
    assert t.links * t.link_length == 10.0 and t.node_mass / t.link_length == pytest.approx(0.030)  # 30 g/m
    assert t.anchored and t.anchor == (1.0, 0.0, 0.0)
    assert (c.rates.physics_hz, c.rates.sensor_hz, c.steps_per_frame, c.frame_us) == (1000, 250, 4, 4000)


def test_paper_preset_is_table_1():
    t = config.load(preset_name="paper").tether
    assert (t.links, t.link_length, t.node_mass, t.stiffness, t.damping, t.anchored) == (
        2,
        0.4,
        0.1,
        0.2,
        0.1,
        False,
    )


@pytest.mark.parametrize("name", config.PRESETS)
def test_printed_config_loads_back_identical(name, tmp_path):
    text = config.to_toml(config.preset(name))
    path = tmp_path / "printed.toml"
    path.write_text(text)
    assert config.load(path) == config.preset(name)
    assert "# N m/rad" in text  # units are printed beside the keys


def test_file_changes_only_its_keys(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("seed = 9\n[tether]\nlinks = 30\nanchor = [2, 0.5, 0]\n[link]\nport = 5001\n")
    c = config.load(path)
    assert (c.seed, c.tether.links, c.tether.anchor, c.link.port) == (9, 30, (2.0, 0.5, 0.0), 5001)
    assert c.tether.node_mass == SimConfig().tether.node_mass and c.vehicle == SimConfig().vehicle


def test_file_preset_and_command_line_preset(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('preset = "paper"\n[tether]\nstiffness = 0.0\n')
    c = config.load(path)
    assert c.preset == "paper" and c.tether.links == 2 and c.tether.stiffness == 0.0
    assert config.load(path, "field").tether.links == 20  # the command line wins


@pytest.mark.parametrize(
    ("text", "key", "words"),
    [
        ("[tether]\nstifness = 1.0\n", "tether.stifness", "unknown key"),
        ('[tether]\nlinks = "many"\n', "tether.links", "expected an integer"),
        ("[tether]\nlinks = 2.5\n", "tether.links", "expected an integer"),
        ("[vehicle]\nmass = -1.0\n", "vehicle.mass", "> 0"),
        ("[vehicle]\ninertia = [1.0, 2.0]\n", "vehicle.inertia", "3 values"),
        ('[vehicle]\nframe = "hexa"\n', "vehicle.frame", "quad_x"),
        ("[rates]\nphysics_hz = 900\n", "rates.physics_hz", "multiple of rates.sensor_hz"),
        ("[rates]\nsensor_hz = 300\n", "rates.sensor_hz", "whole microseconds"),
        ("[tether]\nlinks = 2\n", "tether.anchor", "longer than the distance"),
        ('[link]\nlockstep = "maybe"\n', "link.lockstep", "auto"),
        ('[link]\nspeed = 0\nlockstep = "off"\n', "link.speed", "lockstep"),
        ("[sensors.gps]\nsatellites = true\n", "sensors.gps.satellites", "expected an integer"),
        ("vehicle = 3\n", "vehicle", "expected a table"),
        ('preset = "bench"\n', "preset", "field"),
    ],
)
def test_errors_name_the_file_the_key_and_the_expectation(tmp_path, text, key, words):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as caught:
        config.load(path)
    message = str(caught.value)
    assert str(path) in message and key in message and words in message


def test_unreadable_files_are_errors_too(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        config.load(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[tether\nlinks = 3\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        config.load(broken)


@pytest.mark.integration
def test_command_line_print_config_and_config_error(tmp_path):
    printed = subprocess.run(
        [sys.executable, "-m", "sitl.server_main", "--print-config", "--seed", "5"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    data = tomllib.loads(printed.stdout)
    assert data["seed"] == 5 and data["tether"]["links"] == 20
    through_tethersim = subprocess.run(
        [sys.executable, "-m", "scenarios.cli", "sim", "--print-config"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert tomllib.loads(through_tethersim.stdout)["preset"] == "field"
    bad = tmp_path / "bad.toml"
    bad.write_text("[tether]\nlinks = -3\n")
    result = subprocess.run(
        [sys.executable, "-m", "sitl.server_main", "--config", str(bad)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2
    assert "tether.links" in result.stderr and str(bad) in result.stderr
