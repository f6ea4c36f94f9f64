"""The ArduCopter face without processes: parameter names, units, numbering and refusals over the
one parameter table, and the SRn_ stream parameters acting on links' stream tables."""

from types import SimpleNamespace

import pytest

from autopilot_bridge.face import make_face
from autopilot_bridge.face_ardupilot import ArduPilotFace
from autopilot_bridge.mavlink_gcs import LinkState, _streams
from autopilot_bridge.params import ParamTable


@pytest.fixture
def face():
    f = ArduPilotFace()
    links = [LinkState(None, _streams(f.stream_rates(kind)), kind) for kind in ("gcs", "api", "tcp")]
    f.attach(SimpleNamespace(links=links))
    return f


def test_one_value_two_names_in_ardupilot_units(face):
    table = ParamTable()
    view = face.params(table)
    i = view.index("WPNAV_SPEED")
    assert view.index("MPC_XY_CRUISE") == i  # the flight-stack name reaches the same entry
    assert view.specs[i].name == "WPNAV_SPEED" and view.wire_value(i) == pytest.approx(200.0)
    assert view.set("WPNAV_SPEED", 350.0) is None
    assert table["MPC_XY_CRUISE"] == pytest.approx(3.5)
    assert view.set("MPC_XY_CRUISE", 1.5) is None  # by the stack name: the stack's unit
    assert view.wire_value(i) == pytest.approx(150.0)
    assert "out of range" in view.set("ANGLE_MAX", 9000.0)  # 90 deg: beyond MPC_TILTMAX_AIR's limit
    assert table["MPC_TILTMAX_AIR"] == pytest.approx(35.0)
    assert "integer" in view.set("DISARM_DELAY", 2.5)
    assert view.wire_value(view.index("TET_LENGTH")) == pytest.approx(10.0)  # the tether keeps its name
    assert len(view) == len(table) + 2 + 30  # + ARMING_CHECK, SYSID_THISMAV, SR0..SR2 x 10 groups


def test_enumerations_map_between_numberings(face):
    table = ParamTable()
    view = face.params(table)
    i = view.index("FS_GCS_ENABLE")
    for theirs, ours in ((1, 2), (5, 3), (7, 1), (0, 0)):
        assert view.set("FS_GCS_ENABLE", theirs) is None
        assert table.get_int("NAV_DLL_ACT") == ours
        assert view.wire_value(i) == theirs
    assert view.set("FS_GCS_ENABLE", 3) is None  # SmartRTL: RTL here, read back as RTL
    assert view.wire_value(i) == 1
    assert "must be one of" in view.set("FS_GCS_ENABLE", 2)
    assert "fixed" in view.set("ARMING_CHECK", 0)


def test_sr_parameters_set_the_group_on_that_serial_only(face):
    view = face.params(ParamTable())
    gcs_link, api_link, tcp_link = face.gcs.links
    assert tcp_link.streams["VFR_HUD"].interval_us == 250_000  # EXTRA2 default 4 Hz
    assert view.set("SR0_EXTRA2", 10) is None
    assert tcp_link.streams["VFR_HUD"].interval_us == 100_000
    assert gcs_link.streams["VFR_HUD"].interval_us == 250_000  # SR1: untouched
    assert view.set("SR1_POSITION", 0) is None
    assert gcs_link.streams["GLOBAL_POSITION_INT"].interval_us == 0
    assert api_link.streams["GLOBAL_POSITION_INT"].interval_us > 0
    assert "out of range" in view.set("SR2_EXTRA1", 80)


def test_personalities_by_name():
    assert make_face("px4").name == "px4" and make_face("ardupilot").name == "ardupilot"
    with pytest.raises(ValueError, match="ardupilot"):
        make_face("apm")
