"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) as PX4 answers it, without I/O: a request payload in, replies out.

PX4's server (`src/modules/mavlink/mavlink_ftp.cpp`, `MavlinkFTP::_process_request`) is followed for
the payload layout, the opcodes, the NAK error codes, the sequence numbers (a reply carries the
request's seq_number + 1) and retries (a request whose seq_number + 1 equals that of the last reply
is answered with that reply again, unprocessed). What differs: the file system is a small read-only
table of virtual files given by the caller, one session (PX4 has one too), and every opcode that
would write is refused with a NAK at once, so that no client waits for a timeout. PX4 itself has no
`@PARAM/param.pck` (that is ArduPilot's); a read of it gets ERR_FileNotFound at once, which is what
makes MAVProxy fall back to the parameter protocol immediately (`mavproxy_param.py: ftp_callback`).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field

# Opcodes (PX4 mavlink_ftp.h: enum Opcode; the MAVLink FTP spec).
CMD_NONE, CMD_TERMINATE_SESSION, CMD_RESET_SESSIONS, CMD_LIST_DIRECTORY = 0, 1, 2, 3
CMD_OPEN_FILE_RO, CMD_READ_FILE, CMD_CREATE_FILE, CMD_WRITE_FILE = 4, 5, 6, 7
CMD_REMOVE_FILE, CMD_CREATE_DIRECTORY, CMD_REMOVE_DIRECTORY, CMD_OPEN_FILE_WO = 8, 9, 10, 11
CMD_TRUNCATE_FILE, CMD_RENAME, CMD_CALC_FILE_CRC32, CMD_BURST_READ_FILE = 12, 13, 14, 15
RSP_ACK, RSP_NAK = 128, 129
WRITING_OPCODES = (
    CMD_CREATE_FILE,
    CMD_WRITE_FILE,
    CMD_REMOVE_FILE,
    CMD_CREATE_DIRECTORY,
    CMD_REMOVE_DIRECTORY,
    CMD_OPEN_FILE_WO,
    CMD_TRUNCATE_FILE,
    CMD_RENAME,
)

# NAK error codes, in data[0] (PX4 mavlink_ftp.h: enum ErrorCode).
ERR_NONE, ERR_FAIL, ERR_FAIL_ERRNO, ERR_INVALID_DATA_SIZE, ERR_INVALID_SESSION = 0, 1, 2, 3, 4
ERR_NO_SESSIONS_AVAILABLE, ERR_EOF, ERR_UNKNOWN_COMMAND = 5, 6, 7
ERR_FILE_EXISTS, ERR_FILE_PROTECTED, ERR_FILE_NOT_FOUND = 8, 9, 10

HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst_complete, pad, offset
PAYLOAD_LEN = 251  # FILE_TRANSFER_PROTOCOL.payload
MAX_DATA = PAYLOAD_LEN - HEADER.size  # 239
BURST_CHUNKS = 8  # replies one BurstReadFile request produces before burst_complete (PX4 streams ~35 kB)


@dataclass(frozen=True)
class FtpPayload:
    """The FTP header and data carried in FILE_TRANSFER_PROTOCOL.payload."""

    seq: int
    session: int
    opcode: int
    size: int
    req_opcode: int
    burst_complete: int
    offset: int
    data: bytes

    @classmethod
    def decode(cls, raw: bytes | list[int]) -> FtpPayload:
        raw = bytes(raw).ljust(PAYLOAD_LEN, b"\x00")
        seq, session, opcode, size, req_opcode, burst, _, offset = HEADER.unpack_from(raw)
        return cls(seq, session, opcode, size, req_opcode, burst, offset, raw[HEADER.size :][:MAX_DATA])

    def encode(self) -> list[int]:
        head = HEADER.pack(
            self.seq & 0xFFFF,
            self.session,
            self.opcode,
            self.size,
            self.req_opcode,
            self.burst_complete,
            0,
            self.offset,
        )
        return list((head + self.data[: self.size]).ljust(PAYLOAD_LEN, b"\x00"))

    def path(self) -> str:
        text = self.data[: min(self.size, MAX_DATA)].split(b"\x00", 1)[0]
        return text.decode("utf-8", "replace")


# The virtual file system: path (no leading slash) -> a function returning the file's bytes now.
Files = dict[str, Callable[[], bytes]]


@dataclass
class FtpServer:
    """One FTP server for one ground-station link: at most one open read session, as PX4 has."""

    files: Files = field(default_factory=dict)
    session_open: bool = False
    session_data: bytes = b""
    last_reply: FtpPayload | None = None

    def handle(self, raw_payload: bytes | list[int]) -> list[FtpPayload]:
        """The replies to one request (several for a burst read)."""
        request = FtpPayload.decode(raw_payload)
        last = self.last_reply
        if last is not None and _next(request.seq) == last.seq and request.opcode == last.req_opcode:
            return [last]  # the reply was lost and the client re-sent the request
        replies = self._process(request)
        self.last_reply = replies[-1]
        return replies

    # ---- the opcodes -----------------------------------------------------------------------
    def _process(self, r: FtpPayload) -> list[FtpPayload]:
        if r.size > MAX_DATA:
            return [self._nak(r, ERR_INVALID_DATA_SIZE)]
        op = r.opcode
        if op == CMD_NONE:
            return [self._ack(r)]
        if op == CMD_TERMINATE_SESSION:
            if r.session != 0 or not self.session_open:
                return [self._nak(r, ERR_INVALID_SESSION)]
            self._close()
            return [self._ack(r)]
        if op == CMD_RESET_SESSIONS:
            self._close()
            return [self._ack(r)]
        if op == CMD_LIST_DIRECTORY:
            return [self._list(r)]
        if op == CMD_OPEN_FILE_RO:
            return [self._open(r)]
        if op == CMD_READ_FILE:
            return [self._read(r, r.offset, _next(r.seq), CMD_READ_FILE)]
        if op == CMD_BURST_READ_FILE:
            return self._burst(r)
        if op == CMD_CALC_FILE_CRC32:
            content = self._content(r.path())
            if content is None:
                return [self._nak(r, ERR_FILE_NOT_FOUND)]
            return [self._ack(r, struct.pack("<I", zlib.crc32(content) & 0xFFFFFFFF))]
        if op in WRITING_OPCODES:
            return [self._nak(r, ERR_FILE_PROTECTED)]
        return [self._nak(r, ERR_UNKNOWN_COMMAND)]

    def _content(self, path: str) -> bytes | None:
        make = self.files.get(path.lstrip("/").split("?", 1)[0])
        return None if make is None else make()

    def _list(self, r: FtpPayload) -> FtpPayload:
        """Entries 'F<name>\\t<size>' and 'D<name>' of one directory, from entry number `offset`."""
        directory = r.path().strip("/")
        prefix = f"{directory}/" if directory else ""
        names: dict[str, int | None] = {}
        for path, make in self.files.items():
            if not path.startswith(prefix):
                continue
            rest = path[len(prefix) :]
            head, sep, _ = rest.partition("/")
            names[head] = None if sep else len(make())
        if not names and directory:
            return self._nak(r, ERR_FILE_NOT_FOUND)
        entries = [f"D{n}" if size is None else f"F{n}\t{size}" for n, size in sorted(names.items())]
        entries = entries[r.offset :]
        if not entries:
            return self._nak(r, ERR_EOF)
        data = b""
        for entry in entries:
            chunk = entry.encode() + b"\x00"
            if len(data) + len(chunk) > MAX_DATA:
                break
            data += chunk
        return self._ack(r, data)

    def _open(self, r: FtpPayload) -> FtpPayload:
        if self.session_open:
            return self._nak(r, ERR_NO_SESSIONS_AVAILABLE)
        content = self._content(r.path())
        if content is None:
            return self._nak(r, ERR_FILE_NOT_FOUND)
        self.session_open, self.session_data = True, content
        return self._ack(r, struct.pack("<I", len(content)), session=0)

    def _read(self, r: FtpPayload, offset: int, seq: int, req_opcode: int) -> FtpPayload:
        if r.session != 0 or not self.session_open:
            return self._nak(r, ERR_INVALID_SESSION)
        if offset >= len(self.session_data):
            return FtpPayload(seq, 0, RSP_NAK, 1, req_opcode, 0, offset, bytes([ERR_EOF]))
        chunk = self.session_data[offset : offset + MAX_DATA]
        return FtpPayload(seq, 0, RSP_ACK, len(chunk), req_opcode, 0, offset, chunk)

    def _burst(self, r: FtpPayload) -> list[FtpPayload]:
        """Consecutive chunks from `offset`, each with the next seq; the last says burst_complete or EOF."""
        if r.session != 0 or not self.session_open:
            return [self._nak(r, ERR_INVALID_SESSION)]
        out: list[FtpPayload] = []
        offset, seq = r.offset, _next(r.seq)
        for _ in range(BURST_CHUNKS):
            reply = self._read(r, offset, seq, CMD_BURST_READ_FILE)
            out.append(reply)
            if reply.opcode == RSP_NAK:
                return out
            offset += reply.size
            seq = _next(seq)
        last = out[-1]
        out[-1] = FtpPayload(last.seq, 0, RSP_ACK, last.size, CMD_BURST_READ_FILE, 1, last.offset, last.data)
        return out

    def _close(self) -> None:
        self.session_open, self.session_data = False, b""

    # ---- replies ------------------------------------------------------------------------
    @staticmethod
    def _ack(r: FtpPayload, data: bytes = b"", session: int | None = None) -> FtpPayload:
        return FtpPayload(
            _next(r.seq),
            r.session if session is None else session,
            RSP_ACK,
            len(data),
            r.opcode,
            0,
            r.offset,
            data,
        )

    @staticmethod
    def _nak(r: FtpPayload, error: int) -> FtpPayload:
        return FtpPayload(_next(r.seq), r.session, RSP_NAK, 1, r.opcode, 0, r.offset, bytes([error]))


def _next(seq: int) -> int:
    """The sequence number of the answer to `seq` (16 bits, wrapping)."""
    return (seq + 1) & 0xFFFF
