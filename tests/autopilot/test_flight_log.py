"""The flight log: a closed-loop flight (in-process physics, real files, the real writer thread) read
back with pyulog, PX4's own reader, never with our encoder; and the failures the logger must survive.

Tolerances: after a take-off to 5 m the logged estimate is within 0.5 m of 5 m up; the tether estimate
is valid and pulls mostly down (less than 60 degrees from straight down) at hover.
"""

import math
import os

import numpy as np
import pytest
from closed_loop import ClosedLoop
from pyulog import ULog

from autopilot_bridge import log_topics
from autopilot_bridge.flight_log import FlightLog, LogDirectory
from autopilot_bridge.topics import NavState


class LoggedLoop(ClosedLoop):
    """The closed loop with the flight log attached as main.py attaches it (texts, then the step)."""

    def __init__(self, log_dir, opener=None, **kwargs) -> None:
        super().__init__(**kwargs)
        extra = {"opener": opener} if opener is not None else {}
        self.flight_log = FlightLog(log_dir, self.stack, **extra)
        self.texts: list[tuple[int, str]] = []

    def step(self) -> None:
        if self.steps % 25 == 0:
            self.stack.on_gps(self.gps())
        imu = self.imu()
        self.advance(self.stack.on_imu(imu))
        cmd = self.stack.commander
        texts, cmd.texts = cmd.texts, []
        for severity, text in texts:
            self.texts.append((severity, text))
            self.flight_log.on_text(severity, text)
        self.flight_log.on_step(imu)


def fly(cl: LoggedLoop, altitude: float = 5.0) -> None:
    c = cl.stack.commander
    cl.stack.params.set("MIS_TAKEOFF_ALT", altitude)
    assert cl.run(10.0, until=lambda l: l.stack.commander.preflight_failure() is None)
    assert c.arm().accepted and c.takeoff(math.nan).accepted
    assert cl.run(20.0, until=lambda l: l.stack.commander.mode == NavState.AUTO_LOITER)
    cl.run(2.0)


def only_log(root):
    files = sorted(root.rglob("*.ulg"))
    assert len(files) == 1, files
    return files[0]


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """One flight: take off to 5 m, hover, change a gain in flight, land by disarming; the log read back."""
    root = tmp_path_factory.mktemp("logs")
    cl = LoggedLoop(root)
    fly(cl)
    assert cl.stack.params.set("MPC_XY_P", 0.8) is None
    cl.run(1.0)
    altitude = cl.altitude
    assert cl.stack.commander.disarm(force=True, reason="test over").accepted
    cl.run(0.1)
    cl.flight_log.close()
    path = only_log(root)
    return ULog(str(path)), path, root, altitude, cl


def topic(ulog, name):
    assert name in {d.name for d in ulog.data_list}, f"{name} missing"
    return ulog.get_dataset(name).data  # as docs/telemetry.md shows it


def test_file_lands_in_px4_layout(flown):
    _, path, root, _, _ = flown
    rel = path.relative_to(root).as_posix()
    day, name = rel.split("/")
    assert len(day) == 10 and day[4] == "-" and day[7] == "-"
    assert name.endswith(".ulg") and len(name) == len("HH_MM_SS.ulg") and name[2] == name[5] == "_"


def test_px4_topics_with_px4_fields(flown):
    ulog = flown[0]
    names = {d.name for d in ulog.data_list}
    for logged in (*log_topics.LOGGED, log_topics.GPS):
        assert logged.topic.name in names
    lpos = topic(ulog, "vehicle_local_position")
    for field in ("timestamp", "x", "y", "z", "vx", "vy", "vz", "xy_valid", "ref_lat", "ref_lon", "heading"):
        assert field in lpos
    att = topic(ulog, "vehicle_attitude")
    assert {"q[0]", "q[1]", "q[2]", "q[3]"} <= set(att)
    q = np.stack([att[f"q[{i}]"] for i in range(4)])
    assert np.allclose(np.linalg.norm(q, axis=0), 1.0, atol=1e-4)
    out = topic(ulog, "actuator_outputs")
    assert np.all(out["noutputs"] == 4)
    assert np.all((out["output[0]"] >= 0.0) & (out["output[0]"] <= 1.0))
    status = topic(ulog, "vehicle_status")
    assert np.all(status["arming_state"][:-1] == 2)  # ARMING_STATE_ARMED until the last record
    assert 17 in set(status["nav_state"]) and 4 in set(status["nav_state"])  # AUTO_TAKEOFF, AUTO_LOITER
    imu = topic(ulog, "sensor_combined")
    assert np.median(imu["accelerometer_m_s2[2]"]) == pytest.approx(-9.8, abs=1.0)


def test_timestamps_monotonic(flown):
    ulog = flown[0]
    for d in ulog.data_list:
        t = d.data["timestamp"]
        assert len(t) > 0 and np.all(np.diff(t.astype(np.int64)) > 0), d.name
    assert ulog.start_timestamp <= min(int(d.data["timestamp"][0]) for d in ulog.data_list)


def test_data_plausible_against_the_flight(flown):
    ulog, _, _, altitude, cl = flown
    assert altitude == pytest.approx(5.0, abs=0.5)
    lpos = topic(ulog, "vehicle_local_position")
    z_end = lpos["z"][-20:]
    assert -np.mean(z_end) == pytest.approx(5.0, abs=0.5)
    assert -lpos["z"][0] < 1.0  # the log starts on the ground, at arming
    gps = topic(ulog, "vehicle_gps_position")
    home = cl.stack.commander.home
    assert np.all(np.abs(gps["latitude_deg"] - home.latitude_deg) < 1e-3)
    assert gps["altitude_msl_m"][-1] - gps["altitude_msl_m"][0] == pytest.approx(5.0, abs=1.5)
    tether = topic(ulog, "tether_estimate")
    hover = tether["valid"] == 1
    assert hover.any()
    assert np.degrees(np.median(tether["angle_from_down"][hover])) < 60.0
    assert np.median(tether["tension"][hover]) > 0.5  # 0.3 kg of tether, partly on the ground


def test_parameters_at_arming_and_changes(flown):
    ulog, _, _, _, cl = flown
    params = cl.stack.params
    assert len(ulog.initial_parameters) == len(params)
    assert ulog.initial_parameters["MIS_TAKEOFF_ALT"] == pytest.approx(5.0)
    assert ulog.initial_parameters["MPC_XY_P"] == pytest.approx(0.95)
    assert isinstance(ulog.initial_parameters["EST_USE_TRUTH"], int)
    changes = [(t, name, value) for t, name, value in ulog.changed_parameters if name == "MPC_XY_P"]
    assert len(changes) == 1 and changes[0][2] == pytest.approx(0.8)
    assert changes[0][0] > ulog.start_timestamp


def test_each_statustext_is_a_logged_message(flown):
    ulog, _, _, _, cl = flown
    logged = [(m.log_level - ord("0"), m.message) for m in ulog.logged_messages]
    texts = [m for _, m in logged]
    assert texts[0] == "Armed"
    assert "Disarmed: test over" in texts
    armed_at = ulog.logged_messages[0].timestamp
    assert all(m.timestamp >= armed_at for m in ulog.logged_messages)
    # every STATUSTEXT while armed is in the log, with its severity
    sent_while_armed = cl.texts[cl.texts.index((6, "Armed")) :]
    assert logged == sent_while_armed
    assert ulog.msg_info_dict["sys_name"] == "tethersim"


def test_one_log_per_armed_period(tmp_path):
    cl = LoggedLoop(tmp_path)
    c = cl.stack.commander
    assert cl.run(10.0, until=lambda l: l.stack.commander.preflight_failure() is None)
    for _ in range(2):
        assert c.arm().accepted
        cl.run(0.5)
        assert c.disarm().accepted
        cl.run(0.5)
    cl.flight_log.close()
    entries = LogDirectory(tmp_path).entries()
    assert len(entries) == 2
    for entry in entries:
        ulog = ULog(str(entry.path))
        assert [m.message for m in ulog.logged_messages] == ["Armed", "Disarmed"]


def test_unwritable_log_dir_warns_and_flies_on(tmp_path):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a file where the log directory should be")
    cl = LoggedLoop(blocker)
    fly(cl)
    assert cl.altitude == pytest.approx(5.0, abs=0.5)
    warnings = [t for s, t in cl.texts if s == 4 and t.startswith("Logging failed")]
    assert len(warnings) == 1, cl.texts
    cl.flight_log.close()


def test_full_disk_warns_once_and_flies_on(tmp_path):
    """/dev/full fails every write with ENOSPC, as a full disk does."""
    if not os.path.exists("/dev/full"):
        pytest.fail("/dev/full is needed to reproduce a full disk")
    cl = LoggedLoop(tmp_path, opener=lambda path: open("/dev/full", "wb", buffering=0))
    fly(cl)
    cl.run(3.0)  # several blocks' worth of data after the first failure
    assert cl.altitude == pytest.approx(5.0, abs=0.5)
    warnings = [t for s, t in cl.texts if s == 4 and t.startswith("Logging failed")]
    assert warnings == ["Logging failed: No space left on device"], cl.texts
    cl.flight_log.close()


def test_encoder_refuses_malformed_topics():
    from autopilot_bridge.ulog import Topic

    with pytest.raises(ValueError, match="first field must be uint64_t timestamp"):
        Topic("bad", (("float", "x"),))
    with pytest.raises(ValueError, match="unknown ULog type 'float32'"):
        Topic("bad", (("uint64_t", "timestamp"), ("float32", "x")))
    good = Topic("good", (("uint64_t", "timestamp"), ("float[3]", "v")))
    with pytest.raises(ValueError, match="array of 3 expected, got 2"):
        good.pack((0, [1.0, 2.0]))


def test_a_fault_in_the_logger_ends_the_log_not_the_flight(tmp_path, monkeypatch):
    """A bug in a sampler (here: one made to raise) must not stop the control loop."""
    cl = LoggedLoop(tmp_path)
    calls = []

    def broken(c):
        calls.append(1)
        raise ZeroDivisionError("a sampler bug")

    broken_topic = log_topics.Logged(log_topics.TETHER_ESTIMATE, 25.0, broken)
    monkeypatch.setattr(log_topics, "LOGGED", (*log_topics.LOGGED[:-1], broken_topic))
    fly(cl)
    assert cl.altitude == pytest.approx(5.0, abs=0.5)  # fly() took off to 5 m regardless
    assert len(calls) == 1  # the log was given up at the first fault, not retried every step
    assert [t for s, t in cl.texts if t.startswith("Logging failed")] == ["Logging failed: ZeroDivisionError"]
    cl.flight_log.close()
    (path,) = tmp_path.rglob("*.ulg")
    ulog = ULog(str(path))  # what came before the fault is kept, and the log says why it ends
    texts = [m.message for m in ulog.logged_messages]
    assert texts[0] == "Armed" and texts[-1] == "Logging stopped: ZeroDivisionError('a sampler bug')"
    assert ulog.logged_messages[-1].log_level == ord("3")  # MAV_SEVERITY_ERROR
    assert "Takeoff complete" in [t for _, t in cl.texts] and "Takeoff complete" not in texts
