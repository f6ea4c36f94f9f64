"""The mission store and the MAVLink mission protocol as a state machine, without I/O.

Upload: MISSION_COUNT -> MISSION_REQUEST_INT 0..n-1 <- MISSION_ITEM_INT, then MISSION_ACK; the new
mission replaces the old one only when complete and valid. Download: MISSION_REQUEST_LIST ->
MISSION_COUNT, MISSION_REQUEST(_INT) -> MISSION_ITEM_INT. Clear: MISSION_CLEAR_ALL -> MISSION_ACK.
Geofence and rally lists exist only as empty lists: downloads answer count 0, uploads of a
non-empty list are refused. The handlers return the replies as small records; mavlink_gcs encodes them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

# MAVLink numbers used here (from the common dialect).
MISSION_TYPE_MISSION, MISSION_TYPE_FENCE, MISSION_TYPE_RALLY, MISSION_TYPE_ALL = 0, 1, 2, 255
RESULT_ACCEPTED, RESULT_ERROR, RESULT_UNSUPPORTED_FRAME, RESULT_UNSUPPORTED = 0, 1, 2, 3
RESULT_NO_SPACE, RESULT_INVALID, RESULT_INVALID_SEQUENCE, RESULT_DENIED = 4, 5, 13, 14
RESULT_INVALID_PARAM1, RESULT_INVALID_PARAM2 = 6, 7
RESULT_INVALID_PARAM5_X, RESULT_INVALID_PARAM6_Y, RESULT_INVALID_PARAM7 = 10, 11, 12
RESULT_OPERATION_CANCELLED = 15

CMD_WAYPOINT, CMD_LOITER_UNLIM, CMD_LOITER_TIME, CMD_RTL, CMD_LAND, CMD_TAKEOFF = 16, 17, 19, 20, 21, 22
CMD_DO_CHANGE_SPEED, CMD_DO_JUMP, CMD_CONDITION_YAW = 178, 177, 115
NAV_COMMANDS = (CMD_WAYPOINT, CMD_LOITER_UNLIM, CMD_LOITER_TIME, CMD_RTL, CMD_LAND, CMD_TAKEOFF)
# Items that name no place and are done at once (the navigator moves on to the next item).
ACTION_COMMANDS = (CMD_DO_CHANGE_SPEED, CMD_DO_JUMP, CMD_CONDITION_YAW)
SUPPORTED_COMMANDS = (*NAV_COMMANDS, *ACTION_COMMANDS)
FRAME_GLOBAL, FRAME_MISSION, FRAME_GLOBAL_RELATIVE_ALT = 0, 2, 3
FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT = 5, 6
GLOBAL_FRAMES = (FRAME_GLOBAL, FRAME_GLOBAL_INT)
RELATIVE_FRAMES = (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT)
MAX_ITEMS = 500
UPLOAD_RETRY_S = 1.0  # wall clock: the peer's pace
UPLOAD_RETRIES = 5


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT: x, y in degE7 for global frames, z metres (AMSL or relative to home)."""

    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = math.nan
    x: int = 0
    y: int = 0
    z: float = 0.0
    autocontinue: int = 1

    @property
    def latitude_deg(self) -> float:
        return self.x * 1e-7

    @property
    def longitude_deg(self) -> float:
        return self.y * 1e-7

    @property
    def has_position(self) -> bool:
        """Whether the item names a place (PX4: lat/lon 0 means here for takeoff and land)."""
        return self.command in (CMD_WAYPOINT, CMD_LOITER_UNLIM, CMD_LOITER_TIME) or (
            self.command in (CMD_TAKEOFF, CMD_LAND) and (self.x != 0 or self.y != 0)
        )


# Replies handed back to the MAVLink module.
@dataclass(frozen=True)
class SendRequest:
    seq: int
    mission_type: int


@dataclass(frozen=True)
class SendAck:
    result: int
    mission_type: int


@dataclass(frozen=True)
class SendCount:
    count: int
    mission_type: int


@dataclass(frozen=True)
class SendItem:
    item: MissionItem
    mission_type: int


Reply = SendRequest | SendAck | SendCount | SendItem
# validate(items) -> (result, reason): the flight stack checks altitudes and reach against home.
Validator = Callable[[list[MissionItem]], tuple[int, str]]


def check_item_syntax(item: MissionItem) -> tuple[int, str]:
    """The checks that need no vehicle state: command, frame, finite numbers, coordinates."""
    if item.command not in SUPPORTED_COMMANDS:
        return RESULT_UNSUPPORTED, f"item {item.seq}: command {item.command} not supported"
    if item.command == CMD_DO_CHANGE_SPEED:
        if not (math.isfinite(item.param2) and item.param2 > 0.0):
            return RESULT_INVALID_PARAM2, f"item {item.seq}: speed must be > 0"
        return RESULT_ACCEPTED, ""
    if item.command == CMD_DO_JUMP:
        if not (math.isfinite(item.param1) and item.param1 >= 0 and item.param1 == int(item.param1)):
            return RESULT_INVALID_PARAM1, f"item {item.seq}: jump target must be an item number"
        if not (math.isfinite(item.param2) and item.param2 >= -1):
            return RESULT_INVALID_PARAM2, f"item {item.seq}: repeat count must be >= -1"
        return RESULT_ACCEPTED, ""
    if item.command == CMD_CONDITION_YAW:
        if not math.isfinite(item.param1):
            return RESULT_INVALID_PARAM1, f"item {item.seq}: heading must be a number"
        return RESULT_ACCEPTED, ""
    if item.command == CMD_RTL:
        return RESULT_ACCEPTED, ""
    if item.frame not in GLOBAL_FRAMES + RELATIVE_FRAMES:
        return RESULT_UNSUPPORTED_FRAME, f"item {item.seq}: frame {item.frame} not supported"
    if item.has_position:
        if not (-900_000_000 <= item.x <= 900_000_000) or (item.x == 0 and item.y == 0):
            return RESULT_INVALID_PARAM5_X, f"item {item.seq}: invalid latitude"
        if not (-1_800_000_000 <= item.y <= 1_800_000_000):
            return RESULT_INVALID_PARAM6_Y, f"item {item.seq}: invalid longitude"
    if item.command != CMD_LAND and not math.isfinite(item.z):
        return RESULT_INVALID_PARAM7, f"item {item.seq}: altitude must be a number"
    if item.command == CMD_LOITER_TIME and not (math.isfinite(item.param1) and item.param1 >= 0.0):
        return RESULT_INVALID_PARAM1, f"item {item.seq}: loiter time must be >= 0"
    return RESULT_ACCEPTED, ""


class MissionStore:
    """The active mission, the current item, and the protocol transactions with ground stations."""

    def __init__(self, validate: Validator | None = None) -> None:
        self.items: list[MissionItem] = []
        self.current = 0
        self.version = 0  # bumps whenever the mission or the current item changes
        self.validate = validate
        self._upload: list[MissionItem] | None = None
        self._upload_count = 0
        self._upload_last_activity = 0.0
        self._upload_retries = 0
        self.last_rejection = ""

    # ---- upload -----------------------------------------------------------------------
    def on_count(self, count: int, mission_type: int, now_wall: float) -> list[Reply]:
        if mission_type != MISSION_TYPE_MISSION:
            return [SendAck(RESULT_ACCEPTED if count == 0 else RESULT_UNSUPPORTED, mission_type)]
        if count < 0 or count > MAX_ITEMS:
            return [SendAck(RESULT_NO_SPACE, mission_type)]
        if count == 0:
            self._replace([])
            return [SendAck(RESULT_ACCEPTED, mission_type)]
        self._upload = []
        self._upload_count = count
        self._upload_last_activity = now_wall
        self._upload_retries = 0
        return [SendRequest(0, mission_type)]

    def on_item(self, item: MissionItem, mission_type: int, now_wall: float) -> list[Reply]:
        if mission_type != MISSION_TYPE_MISSION or self._upload is None:
            return [SendAck(RESULT_DENIED if self._upload is None else RESULT_UNSUPPORTED, mission_type)]
        expected = len(self._upload)
        if item.seq != expected:
            return (
                [SendRequest(expected, mission_type)]
                if item.seq < expected
                else [SendAck(RESULT_INVALID_SEQUENCE, mission_type)]
            )
        self._upload.append(item)
        self._upload_last_activity = now_wall
        self._upload_retries = 0
        if len(self._upload) < self._upload_count:
            return [SendRequest(len(self._upload), mission_type)]
        items, self._upload = self._upload, None
        result, reason = self._check(items)
        if result != RESULT_ACCEPTED:
            self.last_rejection = reason
            return [SendAck(result, mission_type)]
        self._replace(items)
        return [SendAck(RESULT_ACCEPTED, mission_type)]

    def poll(self, now_wall: float) -> list[Reply]:
        """Re-request a lost item, or give the upload up after several silent retries."""
        if self._upload is None or now_wall - self._upload_last_activity < UPLOAD_RETRY_S:
            return []
        self._upload_retries += 1
        self._upload_last_activity = now_wall
        if self._upload_retries > UPLOAD_RETRIES:
            self._upload = None
            return [SendAck(RESULT_OPERATION_CANCELLED, MISSION_TYPE_MISSION)]
        return [SendRequest(len(self._upload), MISSION_TYPE_MISSION)]

    @property
    def uploading(self) -> bool:
        return self._upload is not None

    # ---- download, clear, current -----------------------------------------------------
    def on_request_list(self, mission_type: int) -> list[Reply]:
        count = len(self.items) if mission_type == MISSION_TYPE_MISSION else 0
        return [SendCount(count, mission_type)]

    def on_request(self, seq: int, mission_type: int) -> list[Reply]:
        if mission_type != MISSION_TYPE_MISSION or not 0 <= seq < len(self.items):
            return [SendAck(RESULT_INVALID_SEQUENCE, mission_type)]
        return [SendItem(self.items[seq], mission_type)]

    def on_clear(self, mission_type: int) -> list[Reply]:
        if mission_type in (MISSION_TYPE_MISSION, MISSION_TYPE_ALL):
            self._upload = None
            self._replace([])
        return [SendAck(RESULT_ACCEPTED, mission_type)]

    def set_current(self, seq: int) -> bool:
        if not 0 <= seq < len(self.items):
            return False
        self.current = seq
        self.version += 1
        return True

    def _check(self, items: list[MissionItem]) -> tuple[int, str]:
        for item in items:
            result, reason = check_item_syntax(item)
            if result != RESULT_ACCEPTED:
                return result, reason
            if item.command == CMD_DO_JUMP and not (0 <= int(item.param1) < len(items)):
                return RESULT_INVALID_PARAM1, f"item {item.seq}: no item {int(item.param1)} to jump to"
            if item.command == CMD_DO_JUMP and int(item.param1) == item.seq:
                return RESULT_INVALID_PARAM1, f"item {item.seq}: jump to itself"
        if self.validate is not None:
            return self.validate(items)
        return RESULT_ACCEPTED, ""

    def _replace(self, items: list[MissionItem]) -> None:
        self.items = items
        self.current = 0
        self.version += 1
