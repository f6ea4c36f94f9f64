"""What every scenario run's flight.mcap must satisfy, whichever mode wrote it (used by the direct and
sitl tests): read with the `mcap` reader, protobuf decoded from the schemas stored in the file, JSON
validated against them; one message per channel per CSV row; the 3D messages are the CSV's NED in ENU."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "telemetry"))
from foxglove_readers import read_mcap


def csv_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def check_estimate_follows_truth(mcap, vehicle: str) -> None:
    """The autopilot's GLOBAL_POSITION_INT, put on the simulated clock, rises and falls with the truth.

    The estimate's altitude sits a constant offset from the truth (its origin is the first, noisy GPS
    fix, as PX4's is); what a wrong clock would show is that offset changing through the climb and the
    descent: half a second off spreads it by about 0.4 m in the library's hover; aligned, under 0.1 m.
    """
    truth = mcap.messages[f"/{vehicle}/location/truth"]
    stamps = np.array([stamp for stamp, _ in truth])
    offsets = []
    for stamp, fix in mcap.messages[f"/{vehicle}/location/estimate"]:
        nearest = truth[int(np.clip(np.searchsorted(stamps, stamp), 0, len(truth) - 1))][1]
        offsets.append(fix.altitude - nearest.altitude)
    assert len(offsets) > 100
    assert abs(float(np.median(offsets))) < 2.0, f"estimate {np.median(offsets):.2f} m from the truth"
    spread = float(np.percentile(offsets, 99) - np.percentile(offsets, 1))
    assert spread < 0.3, f"the estimate-truth offset varies by {spread:.2f} m: the clocks disagree"


def check_flight_mcap(out: Path, vehicle: str, with_mavlink: bool = False) -> None:
    """What every run's flight.mcap must satisfy, whichever mode wrote it."""
    rows = csv_rows(out / "timeseries.csv")
    mcap = read_mcap(out / "flight.mcap")
    expected = {
        f"/{vehicle}/tf": "foxglove.FrameTransform",
        f"/{vehicle}/pose": "foxglove.PoseInFrame",
        f"/{vehicle}/tether/scene": "foxglove.SceneUpdate",
        f"/{vehicle}/location/truth": "foxglove.LocationFix",
        f"/{vehicle}/tether/state": "tethersim.tether.state",
        f"/{vehicle}/timeseries": "tethersim.scenario.timeseries",
    }
    found = {topic: name for topic, (name, _) in mcap.schemas.items()}
    assert {topic: found.get(topic) for topic in expected} == expected
    mavlink = {topic for topic in found if topic not in expected}
    if not with_mavlink:
        assert not mavlink, mavlink
    else:
        assert {f"/{vehicle}/mavlink/HEARTBEAT", f"/{vehicle}/mavlink/ATTITUDE"} <= mavlink
        assert found[f"/{vehicle}/location/estimate"] == "foxglove.LocationFix"
        assert all(t.startswith(f"/{vehicle}/mavlink/") for t in mavlink - {f"/{vehicle}/location/estimate"})
        check_estimate_follows_truth(mcap, vehicle)
    for topic in expected:
        assert mcap.counts[topic] == len(rows) == len(mcap.messages[topic]), topic
    series = mcap.messages[f"/{vehicle}/timeseries"]
    every = max(1, len(rows) // 25)
    for (stamp, row), csv_row in zip(series[::every], rows[::every], strict=True):
        assert stamp == round(float(csv_row["time"]) * 1e9)  # log time = simulation time
        assert row["mode"] == csv_row["mode"]
        assert row["north"] == pytest.approx(float(csv_row["north"]), rel=1e-9, abs=1e-9)
    transforms = dict(mcap.messages[f"/{vehicle}/tf"])
    scenes = dict(mcap.messages[f"/{vehicle}/tether/scene"])
    plots = dict(mcap.messages[f"/{vehicle}/tether/state"])
    for csv_row in rows[:: max(1, len(rows) // 25)]:
        stamp = round(float(csv_row["time"]) * 1e9)
        n, e, d = (float(csv_row[k]) for k in ("north", "east", "down"))
        t = transforms[stamp].translation
        assert (t.x, t.y, t.z) == pytest.approx((e, n, -d), abs=1e-6)
        q = [float(csv_row[k]) for k in ("q_x", "q_y", "q_z", "q_w")]
        forward_ned = Rotation.from_quat(q).apply([1.0, 0.0, 0.0])
        r = transforms[stamp].rotation
        forward = Rotation.from_quat([r.x, r.y, r.z, r.w]).apply([1.0, 0.0, 0.0])
        np.testing.assert_allclose(forward, (forward_ned[1], forward_ned[0], -forward_ned[2]), atol=1e-5)
        strip = next(entity for entity in scenes[stamp].entities if entity.id == f"{vehicle}/tether").lines[0]
        assert (strip.points[0].x, strip.points[0].y, strip.points[0].z) == pytest.approx(
            (e, n, -d), abs=1e-6
        )
        assert plots[stamp]["link_angles_deg"][0] == pytest.approx(float(csv_row["theta_1"]), abs=1e-6)
        assert plots[stamp]["tension_at_vehicle_n"] == pytest.approx(
            float(csv_row["tension"]), rel=1e-6, abs=1e-9
        )
