"""Unitree Go2 through the official Python SDK (``unitree_sdk2py``; extra ``go2``).

:class:`Go2Link` is what ``panos run RUN_DIR --robot go2 --interface NIC`` uses. The SDK speaks DDS
(Cyclone DDS) on the robot's network: it subscribes to ``rt/lowstate`` (``unitree_go::msg::dds_::
LowState_``: motors, IMU, foot forces) and ``rt/sportmodestate`` (``SportModeState_``: body velocity,
foot positions and speeds) — the very messages the ``go2`` preset's extractors read from
``unitree_ros2`` bags, with the same field names — takes JPEG frames from the SDK's
``VideoClient`` (the ``videohub`` service) on a worker thread at camera rate, and commands
``SportClient.Move(vx, 0, 0)`` every control period (``StopMove`` at exit). The sport service itself
stops the robot when Move requests stop arriving.
"""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace
from typing import Any

import numpy as np

from panos.data.presets import GO2
from panos.runtime.controller import ModelController
from panos.runtime.extras import require

#: The go2 preset's topics: the messages built here are read as a recorded Go2 bag is.
LOWSTATE_TOPIC = GO2.streams["joints"].topic
SPORTSTATE_TOPIC = GO2.streams["feet"].topic
CAMERA_TOPIC = GO2.streams["camera"].topic


def _stamp(t_ns: int) -> SimpleNamespace:
    return SimpleNamespace(stamp=SimpleNamespace(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000))


def jpeg_message(data: Any, now_ns: int) -> SimpleNamespace:
    """VideoClient JPEG bytes as a CompressedImage-shaped message."""
    return SimpleNamespace(
        header=_stamp(now_ns), format="jpeg", data=np.asarray(bytearray(data), dtype=np.uint8)
    )


class Go2Link:
    """The Go2 over the Unitree SDK (a :class:`panos.runtime.loop.RobotLink`).

    Args:
        controller: the model controller (its ``go2`` preset names the topics).
        domain_id: DDS domain (the robot uses 0).
        interface: network interface connected to the robot (e.g. ``eth0``; ``lo`` for loopback).
        camera_hz: frames requested per second.
        rpc_timeout_s: timeout of the video and StopMove calls.
    """

    name = "go2"

    @property
    def address(self) -> str:
        """The DDS domain and interface, as errors name them."""
        return f"DDS domain {self.domain_id} on {self.interface or 'the default interface'}"

    def __init__(
        self,
        controller: ModelController,
        domain_id: int = 0,
        interface: str | None = None,
        camera_hz: float = 10.0,
        rpc_timeout_s: float = 0.5,
    ) -> None:
        require("unitree_sdk2py", "go2")
        from panos.runtime.dds import check_interface

        check_interface(interface)  # the SDK only says "channel factory init error"
        preset: Any = getattr(controller.sensors, "preset", None)
        streams = preset.streams if preset is not None else {}
        self.lowstate_topic = streams["joints"].topic if "joints" in streams else LOWSTATE_TOPIC
        self.sport_topic = streams["feet"].topic if "feet" in streams else SPORTSTATE_TOPIC
        self.camera_topic = streams["camera"].topic if "camera" in streams else CAMERA_TOPIC
        self.domain_id = domain_id
        self.interface = interface
        self.camera_period_s = 1.0 / camera_hz
        self.rpc_timeout_s = rpc_timeout_s
        self.image_errors = 0
        self._queue: list[tuple[str, Any, int]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._arrived = threading.Event()
        self._thread: threading.Thread | None = None
        self._subs: list[Any] = []
        self.sport: Any = None
        self.video: Any = None

    def _push(self, topic: str) -> Any:
        trigger = topic == self.lowstate_topic

        def handler(msg: Any) -> None:
            item = (topic, msg, time.time_ns())
            with self._lock:
                self._queue.append(item)
            if trigger:  # the lowstate (joints) paces the ticks
                self._arrived.set()

        return handler

    def open(self) -> None:
        """Join the robot's DDS domain, subscribe to the states, start the sport and video clients."""
        from unitree_sdk2py.core.channel import ChannelFactoryInitialize, ChannelSubscriber
        from unitree_sdk2py.go2.sport.sport_client import SportClient
        from unitree_sdk2py.go2.video.video_client import VideoClient
        from unitree_sdk2py.idl.unitree_go.msg.dds_ import LowState_, SportModeState_

        try:
            ChannelFactoryInitialize(self.domain_id, self.interface)
        except Exception as exc:  # the SDK raises a bare Exception ("channel factory init error")
            raise ConnectionError(
                f"the Unitree SDK could not join DDS domain {self.domain_id} on interface "
                f"{self.interface or '(default)'}: {exc}; check --interface and --domain-id"
            ) from None
        for name, idl, topic in (
            ("rt/lowstate", LowState_, self.lowstate_topic),
            ("rt/sportmodestate", SportModeState_, self.sport_topic),
        ):
            sub = ChannelSubscriber(name, idl)
            sub.Init(self._push(topic), 10)
            self._subs.append(sub)
        self.sport = SportClient()
        self.sport.SetTimeout(self.rpc_timeout_s)
        self.sport.Init()
        self.video = VideoClient()
        self.video.SetTimeout(self.rpc_timeout_s)
        self.video.Init()
        self._thread = threading.Thread(target=self._camera_loop, name="panos-go2-camera", daemon=True)
        self._thread.start()

    def _camera_loop(self) -> None:
        while not self._stop.is_set():
            t = time.monotonic()
            try:
                code, data = self.video.GetImageSample()
                if code == 0 and data:
                    now = time.time_ns()
                    with self._lock:
                        self._queue.append((self.camera_topic, jpeg_message(data, now), now))
                else:
                    self.image_errors += 1
            except Exception:  # a lost frame ages out; the guard falls back on a stale image
                self.image_errors += 1
            self._stop.wait(max(0.0, self.camera_period_s - (time.monotonic() - t)))

    def poll(self) -> list[tuple[str, Any, int]]:
        """State samples and frames received since the last poll."""
        self._arrived.clear()  # the next lowstate from now on triggers the next tick
        with self._lock:
            out, self._queue = self._queue, []
        return out

    def wait_for_sample(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` until a lowstate sample arrived since the last poll."""
        return self._arrived.wait(timeout_s)

    def send(self, v_mps: float) -> None:
        """``SportClient.Move(v, 0, 0)`` (no reply awaited)."""
        self.sport.Move(float(v_mps), 0.0, 0.0)

    def stop(self) -> None:
        """``SportClient.StopMove()``."""
        self.sport.StopMove()

    def close(self) -> None:
        """Stop the camera thread and the subscriptions."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for sub in self._subs:
            sub.Close()
        self._subs.clear()
