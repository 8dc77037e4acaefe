"""The simulator's topic names, in one place: the ``sim`` preset reads them (:mod:`panos.data.presets`,
what ingest and the runtime listen to) and the simulator writes on them (:mod:`panos.sim.messages`).

Plain strings with no imports, so the lowest layer can hold them and every reader shares them.
"""

from __future__ import annotations

TOPIC_CAMERA = "/sim/camera/image_raw/compressed"
TOPIC_JOINTS = "/sim/joint_states"
TOPIC_FEET = "/sim/status/feet"
TOPIC_ODOM = "/sim/odometry"
TOPIC_CMD = "/sim/cmd_vel"
TOPIC_EVENTS = "/sim/events"
TOPIC_METADATA = "/sim/metadata"
#: ``/sim/imu/<site>`` for each IMU site of the robot (``panos.sim.world.IMU_SITES``).
TOPIC_IMU_PREFIX = "/sim/imu/"
