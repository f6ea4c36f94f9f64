"""The mission protocol state machine: upload, download, clear, current; empty fence and rally."""

from autopilot_bridge import mission as m


def wp(
    seq, lat=473977420, lon=85455940, alt=3.0, command=m.CMD_WAYPOINT, frame=m.FRAME_GLOBAL_RELATIVE_ALT_INT
):
    return m.MissionItem(seq=seq, frame=frame, command=command, x=lat, y=lon, z=alt)


def upload(store, items):
    replies = store.on_count(len(items), m.MISSION_TYPE_MISSION, 0.0)
    for item in items:
        assert replies == [m.SendRequest(item.seq, m.MISSION_TYPE_MISSION)]
        replies = store.on_item(item, m.MISSION_TYPE_MISSION, 0.0)
    return replies


def test_upload_then_download_round_trip():
    store = m.MissionStore()
    items = [
        wp(0, command=m.CMD_TAKEOFF, lat=0, lon=0),
        wp(1),
        wp(2, lat=473977900),
        wp(3, command=m.CMD_LAND),
    ]
    assert upload(store, items) == [m.SendAck(m.RESULT_ACCEPTED, m.MISSION_TYPE_MISSION)]
    assert store.on_request_list(m.MISSION_TYPE_MISSION) == [m.SendCount(4, m.MISSION_TYPE_MISSION)]
    assert [r.item for r in (store.on_request(i, 0)[0] for i in range(4))] == items
    assert store.on_request(4, 0) == [m.SendAck(m.RESULT_INVALID_SEQUENCE, 0)]


def test_duplicate_item_is_re_requested_and_a_skip_is_refused():
    store = m.MissionStore()
    store.on_count(3, 0, 0.0)
    store.on_item(wp(0), 0, 0.0)
    assert store.on_item(wp(0), 0, 0.0) == [m.SendRequest(1, 0)]
    assert store.on_item(wp(2), 0, 0.0) == [m.SendAck(m.RESULT_INVALID_SEQUENCE, 0)]


def test_invalid_mission_is_refused_and_the_old_one_kept():
    store = m.MissionStore()
    upload(store, [wp(0)])
    version = store.version
    assert upload(store, [wp(0), wp(1, command=183)]) == [m.SendAck(m.RESULT_UNSUPPORTED, 0)]
    assert upload(store, [wp(0, lat=950000000)]) == [m.SendAck(m.RESULT_INVALID_PARAM5_X, 0)]
    assert upload(store, [wp(0, frame=1)]) == [m.SendAck(m.RESULT_UNSUPPORTED_FRAME, 0)]
    assert upload(store, [wp(0, alt=float("nan"))]) == [m.SendAck(m.RESULT_INVALID_PARAM7, 0)]
    assert len(store.items) == 1 and store.version == version


def test_vehicle_validator_can_refuse():
    store = m.MissionStore(validate=lambda items: (m.RESULT_INVALID_PARAM7, "too far"))
    assert upload(store, [wp(0)]) == [m.SendAck(m.RESULT_INVALID_PARAM7, 0)]
    assert store.items == [] and store.last_rejection == "too far"


def test_clear_and_set_current():
    store = m.MissionStore()
    upload(store, [wp(0), wp(1)])
    assert store.set_current(1) and store.current == 1
    assert not store.set_current(5) and store.current == 1
    assert store.on_clear(0) == [m.SendAck(m.RESULT_ACCEPTED, 0)]
    assert store.items == [] and store.on_request_list(0) == [m.SendCount(0, 0)]


def test_fence_and_rally_are_empty_lists():
    store = m.MissionStore()
    for kind in (m.MISSION_TYPE_FENCE, m.MISSION_TYPE_RALLY):
        assert store.on_request_list(kind) == [m.SendCount(0, kind)]
        assert store.on_count(0, kind, 0.0) == [m.SendAck(m.RESULT_ACCEPTED, kind)]
        assert store.on_count(2, kind, 0.0) == [m.SendAck(m.RESULT_UNSUPPORTED, kind)]


def test_stalled_upload_is_retried_then_cancelled():
    store = m.MissionStore()
    store.on_count(2, 0, 0.0)
    assert store.poll(0.5) == []
    assert store.poll(1.1) == [m.SendRequest(0, 0)]
    now = 1.1
    for _ in range(m.UPLOAD_RETRIES):
        now += 1.1
        replies = store.poll(now)
    assert replies == [m.SendAck(m.RESULT_OPERATION_CANCELLED, 0)]
    assert not store.uploading
