"""Unit tests of the pure protocol modules: MAVLink FTP (mavlink_ftp) and the signature check
(mavlink_signing). Packets for the signing tests are signed by pymavlink, an independent signer."""

import struct
import time
import zlib

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge import mavlink_ftp as ftp
from autopilot_bridge import mavlink_signing as signing

KEY = bytes(range(32))


def request(seq, opcode, data=b"", session=0, offset=0, size=None):
    size = len(data) if size is None else size
    return list(
        (struct.pack("<HBBBBBBI", seq, session, opcode, size, 0, 0, 0, offset) + data).ljust(251, b"\0")
    )


@pytest.fixture
def server():
    content = bytes(range(256)) * 3  # 768 bytes: four chunks of 239 and one of 51
    return ftp.FtpServer({"dir/file.bin": lambda: content, "top.txt": lambda: b"hello"}), content


def test_every_reply_answers_with_seq_plus_one_and_the_request_opcode(server):
    srv, _ = server
    for seq, opcode, data in [(7, ftp.CMD_NONE, b""), (300, ftp.CMD_LIST_DIRECTORY, b""), (65535, 99, b"")]:
        (reply,) = srv.handle(request(seq, opcode, data))
        assert reply.seq == (seq + 1) & 0xFFFF and reply.req_opcode == opcode


def test_unknown_and_writing_opcodes_are_refused_at_once(server):
    srv, _ = server
    assert srv.handle(request(1, 99))[0].data == bytes([ftp.ERR_UNKNOWN_COMMAND])
    for opcode in ftp.WRITING_OPCODES:
        (reply,) = srv.handle(request(2 + opcode, opcode, b"dir/file.bin"))
        assert (reply.opcode, reply.data) == (ftp.RSP_NAK, bytes([ftp.ERR_FILE_PROTECTED]))
    (reply,) = srv.handle(request(40, ftp.CMD_OPEN_FILE_RO, b"@PARAM/param.pck?withdefaults=1"))
    assert (reply.opcode, reply.data) == (ftp.RSP_NAK, bytes([ftp.ERR_FILE_NOT_FOUND]))
    (reply,) = srv.handle(request(41, ftp.CMD_OPEN_FILE_RO, b"x", size=240))
    assert reply.data == bytes([ftp.ERR_INVALID_DATA_SIZE])


def test_list_open_read_burst_terminate(server):
    srv, content = server
    root = srv.handle(request(1, ftp.CMD_LIST_DIRECTORY, b"/"))[0]
    assert root.opcode == ftp.RSP_ACK and root.data[: root.size].split(b"\0")[:2] == [b"Ddir", b"Ftop.txt\t5"]
    assert srv.handle(request(2, ftp.CMD_LIST_DIRECTORY, b"/", offset=2))[0].data == bytes([ftp.ERR_EOF])
    assert srv.handle(request(3, ftp.CMD_LIST_DIRECTORY, b"nope"))[0].data == bytes([ftp.ERR_FILE_NOT_FOUND])
    opened = srv.handle(request(4, ftp.CMD_OPEN_FILE_RO, b"dir/file.bin"))[0]
    assert opened.opcode == ftp.RSP_ACK and struct.unpack("<I", opened.data[:4])[0] == len(content)
    assert srv.handle(request(5, ftp.CMD_OPEN_FILE_RO, b"top.txt"))[0].data == bytes(
        [ftp.ERR_NO_SESSIONS_AVAILABLE]
    )
    read = srv.handle(request(6, ftp.CMD_READ_FILE, offset=239, size=239))[0]
    assert read.data[: read.size] == content[239:478]
    burst = srv.handle(request(7, ftp.CMD_BURST_READ_FILE, offset=0, size=239))
    got = b"".join(r.data[: r.size] for r in burst if r.opcode == ftp.RSP_ACK)
    assert got == content
    assert [r.seq for r in burst] == list(range(8, 8 + len(burst)))
    assert burst[-1].opcode == ftp.RSP_NAK and burst[-1].data == bytes([ftp.ERR_EOF])
    crc = srv.handle(request(20, ftp.CMD_CALC_FILE_CRC32, b"top.txt"))[0]
    assert struct.unpack("<I", crc.data[:4])[0] == zlib.crc32(b"hello")
    assert srv.handle(request(21, ftp.CMD_TERMINATE_SESSION))[0].opcode == ftp.RSP_ACK
    assert srv.handle(request(22, ftp.CMD_READ_FILE, size=10))[0].data == bytes([ftp.ERR_INVALID_SESSION])
    assert srv.handle(request(23, ftp.CMD_TERMINATE_SESSION))[0].data == bytes([ftp.ERR_INVALID_SESSION])


def test_a_retried_request_gets_the_same_reply_without_being_done_twice(server):
    srv, _ = server
    first = srv.handle(request(9, ftp.CMD_OPEN_FILE_RO, b"top.txt"))
    again = srv.handle(request(9, ftp.CMD_OPEN_FILE_RO, b"top.txt"))  # the ACK was lost
    assert again == first and first[0].opcode == ftp.RSP_ACK  # not "no sessions available"


def signed_packet(key, timestamp, link_id=0, system=255, component=190):
    mav = mavlink.MAVLink(None, system, component)
    mav.signing.secret_key, mav.signing.sign_outgoing = key, True
    mav.signing.link_id, mav.signing.timestamp = link_id, timestamp
    return mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav)


def test_only_packets_signed_with_the_key_and_newer_per_stream_are_accepted():
    now = signing.timestamp_now()
    check = signing.SignatureCheck(KEY)
    first = signed_packet(KEY, now)
    assert check.accept(first, 255, 190)
    assert not check.accept(first, 255, 190)  # replay
    assert check.accept(signed_packet(KEY, now + 5), 255, 190)
    assert not check.accept(signed_packet(KEY, now + 2), 255, 190)  # older than the last of its stream
    assert check.accept(signed_packet(KEY, now + 2, link_id=1), 255, 190)  # another stream: its own clock
    assert not check.accept(signed_packet(bytes(32), now + 10), 255, 190)  # another key
    unsigned = mavlink.MAVLink(None, 255, 190).heartbeat_encode(6, 8, 0, 0, 0).pack(mavlink.MAVLink(None))
    assert not check.accept(unsigned, 255, 190)
    assert not check.accept(signed_packet(KEY, now - 7_000_000, link_id=2), 255, 190)  # > 1 min old, new
    assert check.last_reason == "new stream more than a minute old"


def test_a_bad_signature_does_not_move_the_stream_clock():
    """pymavlink's check_signature would: a forged far-future timestamp would lock the sender out."""
    now = signing.timestamp_now()
    check = signing.SignatureCheck(KEY)
    assert check.accept(signed_packet(KEY, now), 255, 190)
    assert not check.accept(signed_packet(b"\x01" * 32, now + 10**9), 255, 190)
    assert check.accept(signed_packet(KEY, now + 1), 255, 190)


def test_key_files(tmp_path):
    good = tmp_path / "k"
    good.write_text("  " + KEY.hex().upper() + "\n")
    assert signing.load_key(good) == KEY
    for text, words in [("abc", "64 hex digits"), ("g" * 64, "non-hex"), (KEY.hex() + "00", "64 hex digits")]:
        good.write_text(text)
        with pytest.raises(ValueError, match=words) as info:
            signing.load_key(good)
        assert str(good) in str(info.value)
    with pytest.raises(ValueError, match="cannot read"):
        signing.load_key(tmp_path / "missing")
    assert abs(signing.timestamp_now() - (time.time() - 1420070400) * 1e5) < 1e5
