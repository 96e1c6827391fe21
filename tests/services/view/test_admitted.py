"""The view shows only what a consumer would take (services/view/admitted.py, bridge.py).

Real zenoh sessions on loopback: the head tracker's session owns ``head_tracker/pose``; an
intruder's session publishes valid poses on it and raw ones without source info; the view's
bridge, fed by a raw subscription as ``tmsbot view`` feeds it, draws the owner's poses only.
"""

from __future__ import annotations

import asyncio
import json
import time

import pytest

from tmsbot.schemas.geometry import Pose
from tmsbot.schemas.tracking import HeadPose
from tmsbot.services.bus import Bus
from tmsbot.services.recorder.foxglove import FoxgloveConverter
from tmsbot.services.view.admitted import LiveAdmission
from tmsbot.services.view.bridge import ViewBridge

pytest.importorskip("foxglove")


class Mirror:
    """A second server as the bridge sees one: every message logged, by topic."""

    def __init__(self) -> None:
        self.topics: dict[int, str] = {}
        self.logged: dict[str, list[bytes]] = {}

    def add_channel(self, topic, encoding, schema_name, schema_encoding, schema_data) -> int:
        self.topics[len(self.topics)] = topic
        return len(self.topics) - 1

    def log(self, channel_id: int, data: bytes, log_time_ns: int) -> None:
        self.logged.setdefault(self.topics[channel_id], []).append(data)


def pose_of(pub, x: float) -> HeadPose:
    T = Pose(position_m=(x, 0.0, 1.0), orientation_xyzw=(0, 0, 0, 1))
    return HeadPose(header=pub.header(time.time_ns(), "cam"), state="TRACKING", T_cam_head=T)


def test_the_view_draws_the_owner_and_counts_the_intruder(listen_settings, connect_settings):
    import foxglove

    async def main():
        async with (
            Bus(listen_settings, "head-tracker") as owner,
            Bus(connect_settings, "intruder") as intruder,
            Bus(connect_settings, "view") as view,
        ):
            mirror = Mirror()
            bridge = ViewBridge(
                FoxgloveConverter(robot_model=None, rig=view.settings.rig),
                foxglove.Context(),
                mirror=mirror,
            )
            bridge.admit = admission = LiveAdmission(view)
            view.subscribe_raw(f"tmsbot/{view.settings.rig}/**", bridge.on_sample, with_source=True)
            pub = owner.publisher("head_tracker/pose")
            forged = intruder.publisher("head_tracker/pose")
            await pub.wait_matched(5)
            await forged.wait_matched(5)
            key = pub.key_expr
            # The owner first, until the view has taken one (sessions need a moment to meet).
            deadline = time.monotonic() + 5
            while not bridge.counts.received - bridge.counts.refused:
                assert time.monotonic() < deadline, "the view never heard the owner"
                pub.put(pose_of(pub, 0.1))
                await asyncio.sleep(0.05)
            bridge.pump()
            for _ in range(5):
                forged.put(pose_of(forged, 0.9))
                pub.put_raw(pose_of(pub, 0.8).to_json())  # no source info: anonymous
                await asyncio.sleep(0.02)
            pub.put(pose_of(pub, 0.2))
            await asyncio.sleep(0.3)
            bridge.pump()
            drawn = [json.loads(p)["T_cam_head"]["position_m"][0] for p in mirror.logged[key]]
            assert set(drawn) <= {0.1, 0.2} and drawn[-1] == 0.2, drawn
            assert bridge.counts.refused == 10
            assert admission.refused() == {"second_publisher": 10}
            # An unregistered key passes (nothing to check it against).
            assert admission(f"tmsbot/{view.settings.rig}/x/unknown", b"{}", "anonymous", 0)

    asyncio.run(main())


def test_without_admission_the_bridge_keeps_everything():
    """The bridge alone (no ``admit``) keeps what it is given: the check is the view's."""
    import foxglove

    bridge = ViewBridge(FoxgloveConverter(robot_model=None), foxglove.Context(), mirror=Mirror())
    bridge.on_sample("tmsbot/bench/head_tracker/pose", b"not json", 1)
    assert bridge.counts.received == 1 and bridge.counts.refused == 0
