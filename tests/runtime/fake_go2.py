"""A stand-in Go2 built from the Unitree SDK's own pieces (run as a separate process).

``python -m tests.runtime.fake_go2 DOMAIN SECONDS LOG.json [STATE_UNTIL_S]`` publishes
``rt/lowstate`` (100 Hz) and ``rt/sportmodestate`` (50 Hz) with ``ChannelPublisher`` — the states
stop after ``STATE_UNTIL_S`` — serves the ``sport`` (Move, StopMove) and ``videohub``
(GetImageSample, JPEG) RPC services with the SDK's ``Server``, and writes what it received to LOG.
Everything stays on the loopback interface.
"""

from __future__ import annotations

import io
import json
import math
import sys
import threading
import time

import numpy as np
from PIL import Image


def main(argv: list[str]) -> None:
    from unitree_sdk2py.core.channel import ChannelFactoryInitialize, ChannelPublisher
    from unitree_sdk2py.go2.sport.sport_api import (
        SPORT_API_ID_MOVE,
        SPORT_API_ID_STOPMOVE,
        SPORT_API_VERSION,
        SPORT_SERVICE_NAME,
    )
    from unitree_sdk2py.go2.video.video_api import (
        VIDEO_API_ID_GETIMAGESAMPLE,
        VIDEO_API_VERSION,
        VIDEO_SERVICE_NAME,
    )
    from unitree_sdk2py.idl.default import unitree_go_msg_dds__LowState_, unitree_go_msg_dds__SportModeState_
    from unitree_sdk2py.idl.unitree_go.msg.dds_ import LowState_, SportModeState_
    from unitree_sdk2py.rpc.server import Server

    domain, seconds, log_path = int(argv[0]), float(argv[1]), argv[2]
    state_until = float(argv[3]) if len(argv) > 3 else math.inf
    ChannelFactoryInitialize(domain, "lo")
    moves: list[tuple[float, float]] = []
    stops: list[float] = []
    frames = [0]
    lock = threading.Lock()

    def server(name: str, version: str) -> Server:
        s = Server(name)
        s._Server__apiBinarySet = set()  # the SDK initialises it as a dict, whose .add fails
        s._SetApiVersion(version)
        return s

    def on_move(parameter: str) -> tuple[int, str]:
        p = json.loads(parameter)
        with lock:
            moves.append((time.time(), float(p["x"]), float(p["y"]), float(p["z"])))  # type: ignore[arg-type]
        return 0, ""

    def on_stop(parameter: str) -> tuple[int, str]:
        del parameter
        with lock:
            stops.append(time.time())
        return 0, ""

    sink = io.BytesIO()
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)).save(sink, "JPEG")
    jpeg = list(sink.getvalue())

    def on_image(parameter: list[int]) -> tuple[int, list[int]]:
        del parameter
        frames[0] += 1
        return 0, jpeg

    sport = server(SPORT_SERVICE_NAME, SPORT_API_VERSION)
    sport._RegistHandler(SPORT_API_ID_MOVE, on_move, False)
    sport._RegistHandler(SPORT_API_ID_STOPMOVE, on_stop, False)
    sport.Start(False)
    video = server(VIDEO_SERVICE_NAME, VIDEO_API_VERSION)
    video._RegistBinaryHandler(VIDEO_API_ID_GETIMAGESAMPLE, on_image, False)
    video.Start(False)

    low_pub = ChannelPublisher("rt/lowstate", LowState_)
    low_pub.Init()
    sport_pub = ChannelPublisher("rt/sportmodestate", SportModeState_)
    sport_pub.Init()
    t0 = time.monotonic()
    k = 0
    while (t := time.monotonic() - t0) < seconds:
        if t < state_until:
            low = unitree_go_msg_dds__LowState_()
            for j in range(12):
                m = low.motor_state[j]
                m.q, m.dq, m.tau_est = 0.1 * j + 0.01 * math.sin(t), 0.02 * j, 1.0 + j
            low.foot_force = [40, 40, 40, 40]
            low.imu_state.rpy = [0.0, 0.0, 0.0]
            low.imu_state.gyroscope = [0.0, 0.0, 0.0]
            low.tick = k
            low_pub.Write(low)
            if k % 2 == 0:
                st = unitree_go_msg_dds__SportModeState_()
                st.velocity = [0.5, 0.0, 0.0]
                st.foot_force = [40, 40, 40, 40]
                st.foot_position_body = [0.2, -0.1, -0.3, 0.2, 0.1, -0.3, -0.2, -0.1, -0.3, -0.2, 0.1, -0.3]
                st.foot_speed_body = [-0.45, 0.0, 0.0] * 4
                st.imu_state.rpy = [0.0, 0.0, 0.0]
                st.imu_state.gyroscope = [0.0, 0.0, 0.0]
                sport_pub.Write(st)
        k += 1
        time.sleep(max(0.0, t0 + k * 0.01 - time.monotonic()))
    with lock, open(log_path, "w", encoding="utf-8") as f:
        json.dump({"moves": moves, "stops": stops, "frames": frames[0], "state_until": state_until}, f)


if __name__ == "__main__":
    main(sys.argv[1:])
