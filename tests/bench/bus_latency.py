"""One-hop latency of the typed bus API against raw zenoh put/subscribe, same payloads, same run.

Two zenoh sessions on loopback TCP in one process. Raw: ``Publisher.put(bytes)`` to the
subscriber callback (zenoh's thread). Typed: ``Publisher.put(model)`` (encode included) to the
validated model coming out of ``Subscription.get()`` in the asyncio loop. Also the pydantic
encode + decode time of a 512x424 uint16 depth frame. Prints one JSON object.

    python tests/bench/bus_latency.py [--samples 400]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import threading
import time

import numpy as np
import zenoh

from tmsbot.schemas import DepthFrame, Header, Pose, Target
from tmsbot.services.bus import Bus, BusSettings
from tmsbot.services.bus_config import zenoh_config
from tmsbot.services.ports import free_port

GAP_S = 0.004


def percentiles_us(samples_ns: list[int]) -> dict[str, float]:
    a = np.asarray(samples_ns, dtype=float) / 1e3
    return {
        "p50_us": round(float(np.percentile(a, 50)), 1),
        "p99_us": round(float(np.percentile(a, 99)), 1),
        "n": len(a),
    }


def messages(kind: str):
    """A factory of fresh messages of the given kind, and its registry key name."""
    if kind == "pose":

        def make(pub):
            return Target(
                header=pub.header(time.time_ns(), "head"),
                T_head_coil=Pose(position_m=(0.01, 0.02, 0.1), orientation_xyzw=(0, 0, 0, 1)),
            )

        return make, "motion_compensator/target"
    depth = np.random.default_rng(0).integers(500, 4500, (424, 512), dtype=np.uint16)

    def make(pub):
        return DepthFrame.from_array(pub.header(time.time_ns(), "cam"), depth)

    return make, "camera/depth"


async def typed_latency(a: BusSettings, b: BusSettings, kind: str, n: int) -> list[int]:
    make, name = messages(kind)
    async with Bus(a, "bench-a") as bus_a, Bus(b, "bench-b") as bus_b:
        sub = bus_b.subscribe(name)
        pub = bus_a.publisher(name)
        await asyncio.sleep(0.5)
        samples: list[int] = []
        for i in range(n + 20):
            message = make(pub)
            t0 = time.time_ns()
            pub.put(message)
            try:
                await sub.get(timeout=1.0)
            except TimeoutError:
                continue
            if i >= 20:  # warm-up
                samples.append(time.time_ns() - t0)
            await asyncio.sleep(GAP_S)
        return samples


def raw_latency(a: BusSettings, b: BusSettings, kind: str, n: int) -> list[int]:
    make, name = messages(kind)
    key_expr = f"tmsbot/bench/{name}"

    class Counter:
        def __init__(self) -> None:
            self._seq = 0

        def header(self, stamp_ns: int, frame_id: str) -> Header:
            self._seq += 1
            return Header(stamp_ns=stamp_ns, seq=self._seq, frame_id=frame_id)

    payload = make(Counter()).to_json()
    got = threading.Event()
    t_recv = [0]

    def on_sample(sample: zenoh.Sample) -> None:
        sample.payload.to_bytes()
        t_recv[0] = time.time_ns()
        got.set()

    with zenoh.open(zenoh_config(a)) as sa, zenoh.open(zenoh_config(b)) as sb:
        sb.declare_subscriber(key_expr, on_sample)
        pub = sa.declare_publisher(key_expr, express=True)
        time.sleep(0.5)
        samples: list[int] = []
        for i in range(n + 20):
            got.clear()
            t0 = time.time_ns()
            pub.put(payload)
            if not got.wait(1.0):
                continue
            if i >= 20:
                samples.append(t_recv[0] - t0)
            time.sleep(GAP_S)
        return samples


def codec_ms(repeats: int = 200) -> dict[str, float]:
    depth = np.random.default_rng(1).integers(500, 4500, (424, 512), dtype=np.uint16)
    header = Header(stamp_ns=1, seq=0, frame_id="cam")
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        frame = DepthFrame.from_array(header, depth)
        back = DepthFrame.from_json(frame.to_json())
        back.to_array()
        times.append(time.perf_counter() - t0)
    return {
        "median_ms": round(float(np.median(times)) * 1e3, 3),
        "p99_ms": round(float(np.percentile(times, 99)) * 1e3, 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--samples", type=int, default=400)
    args = parser.parse_args()
    result: dict[str, object] = {"benchmark": "bus_latency", "transport": "tcp loopback"}
    for kind in ("pose", "depth_512x424_u16"):
        port = free_port()
        a = BusSettings(connect=[], listen=[f"tcp/127.0.0.1:{port}"])
        b = BusSettings(connect=[f"tcp/127.0.0.1:{port}"], listen=[])
        raw = percentiles_us(raw_latency(a, b, kind, args.samples))
        port = free_port()
        a = BusSettings(connect=[], listen=[f"tcp/127.0.0.1:{port}"])
        b = BusSettings(connect=[f"tcp/127.0.0.1:{port}"], listen=[])
        typed = percentiles_us(asyncio.run(typed_latency(a, b, kind, args.samples)))
        result[kind] = {
            "raw_zenoh": raw,
            "typed_api": typed,
            "p50_ratio": round(typed["p50_us"] / raw["p50_us"], 3),
        }
    result["depth_frame_encode_decode"] = codec_ms()
    result["targets"] = {
        "pose_p50_ratio_max": 1.5,
        "depth_frame_encode_decode_ms_max": 1.0,
    }
    result["met"] = {
        "pose_p50_ratio": result["pose"]["p50_ratio"] <= 1.5,
        "depth_codec": result["depth_frame_encode_decode"]["median_ms"] <= 1.0,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
