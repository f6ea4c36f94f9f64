"""The ULog and the MAVLink log protocol on the real stack: `tethersim sim` + `tethersim autopilot`,
lockstep, real UDP. One flight (take off to 4 m, land, auto-disarm) leaves a log; pyulog reads it;
MAVProxy 1.8.75 (in a pseudo-terminal) and a pymavlink client with QGroundControl's request pattern
download it byte for byte; bad requests get PX4's answers; the log list survives a restart.
"""

import math
import re
import socket
import subprocess
import sys
import time

import pexpect
import pytest
from pyulog import ULog
from stack_procs import ROOT, TETHERSIM, Gcs, Stack, free_port, mavutil, stop_mavproxy

from autopilot_bridge.params import ParamTable

pytestmark = pytest.mark.integration
M = mavutil.mavlink
CHUNK = 90
QGC_BINS = 512  # QGroundControl's LogDownloadController: kTableBins
QGC_CHUNK = QGC_BINS * CHUNK  # kChunkSize


class Flight:
    """The module's stack after its one flight, and the ground station talking to it now."""

    def __init__(self, stack: Stack, gcs: Gcs) -> None:
        self.stack, self.gcs = stack, gcs


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("stacklogs")
    flight = Flight(Stack(tmp), None)
    flight.gcs = Gcs(flight.stack.gcs_remote)
    try:
        gcs = flight.gcs
        gcs.connect()
        gcs.take_off(altitude=math.nan)
        gcs.command(M.MAV_CMD_NAV_LAND)
        gcs.wait_disarmed(timeout=90.0)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:  # the writer thread closes the file just after disarming
            files = log_files(flight.stack)
            if files and closed_log(files[0]):
                break
            time.sleep(0.2)
        yield flight
    finally:
        flight.gcs.close()
        flight.stack.stop()


def closed_log(path) -> bool:
    try:
        return any(m.message.startswith("Disarmed") for m in ULog(str(path)).logged_messages)
    except Exception:  # still being written: pyulog may meet a half-written message
        return False


def log_files(stack):
    return sorted(stack.log_dir.rglob("*.ulg"))


def list_logs(gcs, timeout=10.0):
    """LOG_REQUEST_LIST 0..0xffff as QGC and MAVProxy send it; the LOG_ENTRYs by id."""
    gcs.mav.log_request_list_send(1, 1, 0, 0xFFFF)
    entries = {}
    first = gcs.wait(lambda m: True, ("LOG_ENTRY",), timeout, "LOG_ENTRY")
    if first.num_logs == 0:
        return {}, first
    entries[first.id] = first
    while len(entries) < first.num_logs:
        msg = gcs.wait(lambda m: True, ("LOG_ENTRY",), timeout, "the rest of the LOG_ENTRYs")
        entries[msg.id] = msg
    return entries, first


def test_flight_leaves_a_ulog_pyulog_reads(flown):
    stack = flown.stack
    files = log_files(stack)
    assert len(files) == 1
    rel = files[0].relative_to(stack.log_dir).as_posix()
    assert re.fullmatch(r"\d{4}-\d{2}-\d{2}/\d{2}_\d{2}_\d{2}\.ulg", rel)
    ulog = ULog(str(files[0]))
    lpos = next(d for d in ulog.data_list if d.name == "vehicle_local_position").data
    assert -lpos["z"].min() > 2.0  # it climbed (MIS_TAKEOFF_ALT, 2.5 m by default at least)
    assert -lpos["z"][-1] < 0.5  # and came back down before the log closed
    texts = [m.message for m in ulog.logged_messages]
    assert texts[0] == "Armed" and any(t.startswith("Disarmed") for t in texts)
    assert ulog.initial_parameters["MIS_TAKEOFF_ALT"] == pytest.approx(ParamTable()["MIS_TAKEOFF_ALT"])


def test_log_list_matches_the_directory(flown):
    stack, gcs = flown.stack, flown.gcs
    entries, first = list_logs(gcs)
    files = log_files(stack)
    assert first.num_logs == len(files) == 1
    assert entries[0].size == files[0].stat().st_size
    assert entries[0].last_log_num == 0
    assert abs(entries[0].time_utc - time.time()) < 3600  # the flight's start, UTC


def test_qgc_request_pattern_downloads_byte_for_byte(flown, tmp_path):
    """LogDownloadController: 46080-byte chunks; a gap (here: bins we pretend we lost) re-requested."""
    stack, gcs = flown.stack, flown.gcs
    entries, _ = list_logs(gcs)
    size = entries[0].size
    expected = log_files(stack)[0].read_bytes()
    assert len(expected) == size
    data = bytearray(size)
    chunks = math.ceil(size / QGC_CHUNK)
    dropped = 0
    rerequests = 0
    for chunk in range(chunks):
        start = chunk * QGC_CHUNK
        bins = min(QGC_BINS, math.ceil((size - start) / CHUNK))
        have = [False] * bins
        gcs.mav.log_request_data_send(1, 1, 0, start, bins * CHUNK)
        lose = set(range(5, 12)) if chunk == 0 else set()  # a burst lost on the way, the first time
        deadline = time.monotonic() + 60.0
        while not all(have):
            assert time.monotonic() < deadline, f"chunk {chunk}: {have.count(False)} bins missing"
            msg = gcs.recv(("LOG_DATA",), timeout=0.5)
            if msg is None:  # QGC's 500 ms timeout: re-request the first gap
                first = have.index(False)
                end = first
                while end < bins and not have[end]:
                    end += 1
                gcs.mav.log_request_data_send(1, 1, 0, start + first * CHUNK, (end - first) * CHUNK)
                rerequests += 1
                continue
            assert msg.id == 0 and msg.ofs % CHUNK == 0
            b = (msg.ofs - start) // CHUNK
            if not 0 <= b < bins:
                continue  # the tail of an earlier chunk's stream
            if b in lose:
                lose.discard(b)
                dropped += 1
                continue
            data[msg.ofs : msg.ofs + msg.count] = bytes(msg.data[: msg.count])
            have[b] = True
    assert dropped == 7 and rerequests >= 1
    assert bytes(data) == expected
    gcs.mav.log_request_end_send(1, 1)


class MavProxy:
    """MAVProxy 1.8.75 in a pseudo-terminal, as a user runs it (README: --master=udpin:...)."""

    def __init__(self, port: int, cwd) -> None:
        self.proc = pexpect.spawn(
            sys.executable,
            ["-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{port}", "--nowait"],
            cwd=str(cwd),
            encoding="utf-8",
            codec_errors="replace",
            timeout=60,
        )
        self.proc.expect(r"online system 1|Detected vehicle 1:1|MAV>|AUTO>", timeout=90)

    def run(self, line: str) -> None:
        self.proc.sendline(line)

    def expect(self, pattern: str, timeout: float = 60.0) -> re.Match:
        self.proc.expect(pattern, timeout=timeout)
        return self.proc.match

    def close(self) -> None:
        stop_mavproxy(self.proc)


def test_mavproxy_log_list_and_download(flown, tmp_path):
    stack, gcs = flown.stack, flown.gcs
    gcs.close()  # MAVProxy takes the ground-station port for the length of this test
    expected = log_files(stack)[0].read_bytes()
    proxy = MavProxy(stack.gcs_remote, tmp_path)
    try:
        proxy.expect(r"HEARTBEAT|online|Detected|MAV>|AUTO>|LOITER>", timeout=30)
        time.sleep(1.0)
        proxy.run("log list")
        m = proxy.expect(r"Log 0\s+numLogs 1\s+lastLog 0\s+size (\d+)")
        assert int(m.group(1)) == len(expected)
        proxy.run("log download 0 flight.ulg")
        m = proxy.expect(r"Finished downloading flight\.ulg \((\d+) bytes ([\d.]+) seconds", timeout=120)
        assert int(m.group(1)) == len(expected)
        print("MAVProxy:", proxy.proc.after, proxy.proc.buffer[:60])
    finally:
        proxy.close()
        flown.gcs = Gcs(stack.gcs_remote)  # the port is free again: a ground station for the rest
        flown.gcs.wait(lambda m: True, ("HEARTBEAT",), 30.0, "a heartbeat (udpin learns where to send)")
    assert (tmp_path / "flight.ulg").read_bytes() == expected


def test_mavsdk_log_files_download(flown, tmp_path):
    """MAVSDK 4's LogFiles plugin on the API link: the entry list, then the download, byte for byte."""
    import asyncio

    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.log_files import LogFilesAsync, LogFilesResult

    expected = log_files(flown.stack)[0].read_bytes()
    target = tmp_path / "mavsdk.ulg"

    async def run():
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://0.0.0.0:{flown.stack.api_remote}")
            drone = await mavsdk.first_autopilot(timeout_s=60.0)
            assert drone is not None
            plugin = LogFilesAsync(drone)
            entries = await asyncio.wait_for(plugin.get_entries(), 30.0)
            assert [e.size_bytes for e in entries] == [len(expected)]

            async def download():
                return [item async for item in plugin.download_log_file(entries[0], str(target))]

            results = await asyncio.wait_for(download(), 120.0)
            assert results[-1][0] == LogFilesResult.SUCCESS
            assert results[-1][1].progress == pytest.approx(1.0)

    asyncio.run(run())
    assert target.read_bytes() == expected


def test_request_for_a_missing_log_is_ignored(flown):
    """PX4: "Requested log %u but we only have %u", no LOG_DATA; the next good request is answered."""
    stack, gcs = flown.stack, flown.gcs
    list_logs(gcs)
    gcs.mav.log_request_data_send(1, 1, 7, 0, 0xFFFFFFFF)
    assert gcs.recv(("LOG_DATA",), timeout=2.0) is None
    gcs.mav.log_request_data_send(1, 1, 0, 0, CHUNK)
    msg = gcs.wait(lambda m: True, ("LOG_DATA",), 10.0, "LOG_DATA after a bad request")
    assert msg.id == 0 and msg.ofs == 0 and msg.count == CHUNK
    assert bytes(msg.data) == log_files(stack)[0].read_bytes()[:CHUNK]


def test_offset_past_the_end_gets_an_empty_log_data(flown):
    stack, gcs = flown.stack, flown.gcs
    size = log_files(stack)[0].stat().st_size
    for ofs in (size, size + 10 * CHUNK):
        gcs.mav.log_request_data_send(1, 1, 0, ofs, 0xFFFFFFFF)
        msg = gcs.wait(lambda m, o=ofs: m.ofs == o, ("LOG_DATA",), 10.0, f"LOG_DATA at {ofs}")
        assert msg.count == 0
    gcs.wait(lambda m: m.get_srcComponent() == 1, ("HEARTBEAT",), 10.0, "the autopilot still alive")


def test_logs_list_across_restarts(flown):
    stack, gcs = flown.stack, flown.gcs
    before, _ = list_logs(gcs)
    stack.kill_autopilot()
    stack.start_autopilot()
    gcs.wait(lambda m: m.get_srcComponent() == 1, ("HEARTBEAT",), 60.0, "the restarted autopilot")
    after, _ = list_logs(gcs)
    assert {i: (e.size, e.time_utc) for i, e in after.items()} == {
        i: (e.size, e.time_utc) for i, e in before.items()
    }


def test_erase_during_download_stops_it_and_empties_the_list(flown):
    stack, gcs = flown.stack, flown.gcs
    entries, _ = list_logs(gcs)
    chunks = math.ceil(entries[0].size / CHUNK)
    gcs.mav.log_request_data_send(1, 1, 0, 0, 0xFFFFFFFF)
    gcs.wait(lambda m: m.ofs > 0, ("LOG_DATA",), 10.0, "a download under way")
    gcs.mav.log_erase_send(1, 1)
    received = 2
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:  # what was already on the wire may still arrive
        received += gcs.recv(("LOG_DATA",), timeout=0.1) is not None
    assert gcs.recv(("LOG_DATA",), timeout=2.0) is None
    assert received < chunks / 2  # the erase cut the download short (it takes > 1 s at 150 kB/s)
    entries, first = list_logs(gcs)
    assert entries == {} and first.num_logs == 0
    assert log_files(stack) == []
    gcs.mav.log_request_data_send(1, 1, 0, 0, 0xFFFFFFFF)  # the erased log: no longer there
    assert gcs.recv(("LOG_DATA",), timeout=2.0) is None
    ack = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # and the vehicle still works
    assert ack.result == M.MAV_RESULT_ACCEPTED
    gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)


def test_unwritable_log_dir_warns_and_flight_goes_on(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("the log directory cannot be created under a file")
    stack = Stack(tmp_path, autopilot_args=("--log-dir", str(blocker / "logs")))
    gcs = Gcs(stack.gcs_remote)
    try:
        gcs.connect()
        gcs.take_off()  # reaches AUTO.LOITER at the take-off altitude
        deadline = time.monotonic() + 30.0
        while not any(t.startswith("Logging failed") for t in gcs.texts):
            assert time.monotonic() < deadline, f"no logging warning; texts {gcs.texts}"
            gcs.recv(("STATUSTEXT",), timeout=0.5)
        pos = gcs.wait(lambda m: m.relative_alt > 2000, ("GLOBAL_POSITION_INT",), 30.0, "still flying")
        assert pos.relative_alt > 2000
    finally:
        gcs.close()
        stack.stop()
    assert "flying on without a log" in (tmp_path / "autopilot.log").read_text()



def download(gcs, log_id: int, size: int, timeout: float = 60.0) -> bytes:
    """The whole log, asked for at once, with whatever got lost re-requested after a quiet 0.5 s."""
    data, have = bytearray(size), set()
    chunks = math.ceil(size / CHUNK)
    gcs.mav.log_request_data_send(1, 1, log_id, 0, 0xFFFFFFFF)
    deadline = time.monotonic() + timeout
    while len(have) < chunks:
        assert time.monotonic() < deadline, f"{chunks - len(have)} chunks missing"
        msg = gcs.recv(("LOG_DATA",), timeout=0.5)
        if msg is None:
            first = min(set(range(chunks)) - have)
            gcs.mav.log_request_data_send(1, 1, log_id, first * CHUNK, 0xFFFFFFFF)
            continue
        if msg.id == log_id and msg.count:
            data[msg.ofs : msg.ofs + msg.count] = bytes(msg.data[: msg.count])
            have.add(msg.ofs // CHUNK)
    gcs.mav.log_request_end_send(1, 1)
    return bytes(data)


def test_tethersim_up_flight_leaves_a_ulog_a_gcs_downloads(tmp_path):
    """The issue's "done when": a flight with `tethersim up` leaves a ULog pyulog reads and a ground
    station downloads byte for byte."""
    qgc_port = free_port()
    log_dir = tmp_path / "logs"
    args = ["--speed", "0", "--no-zenoh", "--log-dir", str(log_dir), "--status-interval", "5"]
    for option in ("--gcs-port", "--qgc-port", "--api-port", "--mavsdk-port"):
        args += [option, str(qgc_port if option == "--qgc-port" else free_port())]
    args += ["--sim-port", str(free_port(socket.SOCK_STREAM))]
    with open(tmp_path / "up.log", "wb") as out:
        up = subprocess.Popen([*TETHERSIM, "up", *args], cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)
        gcs = Gcs(qgc_port)
        try:
            gcs.connect(timeout=90.0)
            gcs.take_off()
            gcs.command(M.MAV_CMD_NAV_LAND)
            gcs.wait_disarmed(timeout=90.0)
            deadline = time.monotonic() + 30.0
            while not (log_dir.is_dir() and any(closed_log(p) for p in log_dir.rglob("*.ulg"))):
                assert time.monotonic() < deadline, "no closed ULog after disarming"
                time.sleep(0.2)
            (path,) = log_dir.rglob("*.ulg")
            entries, _ = list_logs(gcs)
            assert entries[0].size == path.stat().st_size
            assert download(gcs, 0, entries[0].size) == path.read_bytes()
        finally:
            gcs.close()
            up.terminate()
            up.wait(30)
    ulog = ULog(str(path))
    lpos = ulog.get_dataset("vehicle_local_position").data
    assert -lpos["z"].min() > 2.0 and -lpos["z"][-1] < 0.5


def test_with_signing_only_signed_log_requests_are_answered(tmp_path):
    """With --signing-key-file, the log protocol sits behind the signature check like everything
    else: an unsigned LOG_ERASE or LOG_REQUEST_LIST is ignored, a signed one is answered."""
    import hashlib

    key = hashlib.sha256(b"log test key").digest()
    (tmp_path / "tethersim.key").write_text(key.hex() + "\n")
    stack = Stack(tmp_path, autopilot_args=("--signing-key-file", str(tmp_path / "tethersim.key")))
    gcs = Gcs(stack.gcs_remote)
    gcs.conn.setup_signing(key, sign_outgoing=True)
    stranger = mavutil.mavlink_connection(f"udpout:127.0.0.1:{stack.gcs_port}", source_system=254)
    try:
        gcs.connect()
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        # An armed heartbeat goes out on the sensor clock, so the flight stack has stepped armed (and
        # opened its log) before the disarm; a disarm in the same loop turn leaves no armed period.
        armed = M.MAV_MODE_FLAG_SAFETY_ARMED
        gcs.wait(lambda m: m.base_mode & armed, ("HEARTBEAT",), 30.0, "armed heartbeat")
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED
        deadline = time.monotonic() + 30.0
        while not any(closed_log(p) for p in log_files(stack)):
            assert time.monotonic() < deadline, "no log after arming and disarming"
            time.sleep(0.2)
        for _ in range(3):
            stranger.mav.log_erase_send(1, 1)
            stranger.mav.log_request_list_send(1, 1, 0, 0xFFFF)
        assert stranger.recv_match(type="LOG_ENTRY", blocking=True, timeout=3.0) is None
        assert len(log_files(stack)) == 1  # the unsigned erase did nothing
        entries, first = list_logs(gcs)
        assert first.num_logs == 1 and entries[0].size == log_files(stack)[0].stat().st_size
    finally:
        stranger.close()
        gcs.close()
        stack.stop()
