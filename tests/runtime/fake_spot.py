"""A stand-in Spot: the bosdyn-api gRPC services the Spot adapter uses, over TLS on 127.0.0.1.

Services (names, types and authorities as a robot's directory lists them): auth, directory,
time-sync, lease, estop, power (only listed), robot-state, image and robot-command. Every call is
recorded, so a test can assert what the real SDK sent over the wire. A test CA and a server
certificate whose SAN holds the authorities the SDK puts in ``grpc.ssl_target_name_override``
(``auth.spot.robot``, ``api.spot.robot``, …) are generated with ``cryptography``.
"""

from __future__ import annotations

import datetime as dt
import io
import threading
import time
from concurrent import futures
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import grpc
import numpy as np
from bosdyn.api import (
    auth_pb2,
    auth_service_pb2_grpc,
    directory_pb2,
    directory_service_pb2_grpc,
    estop_pb2,
    estop_service_pb2_grpc,
    header_pb2,
    image_pb2,
    image_service_pb2_grpc,
    lease_pb2,
    lease_service_pb2_grpc,
    robot_command_pb2,
    robot_command_service_pb2_grpc,
    robot_state_pb2,
    robot_state_service_pb2_grpc,
    time_sync_pb2,
    time_sync_service_pb2_grpc,
)
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID
from PIL import Image

USER, PASSWORD = "panos-test", "not-a-secret"
AUTHORITIES = ("auth.spot.robot", "api.spot.robot", "id.spot.robot", "payload-registration.spot.robot")
SERVICES = {
    "time-sync": "bosdyn.api.TimeSyncService",
    "lease": "bosdyn.api.LeaseService",
    "estop": "bosdyn.api.EstopService",
    "power": "bosdyn.api.PowerService",
    "robot-state": "bosdyn.api.RobotStateService",
    "image": "bosdyn.api.ImageService",
    "robot-command": "bosdyn.api.RobotCommandService",
}
LEGS = ("fl", "fr", "hl", "hr")


def make_tls(directory: Path) -> tuple[Path, bytes, bytes]:
    """(CA certificate file, server key PEM, server certificate PEM) for the authorities."""
    now = dt.datetime.now(dt.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "panos test CA")])
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=1))
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "api.spot.robot")]))
        .issuer_name(ca_name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=1))
        .add_extension(x509.SubjectAlternativeName([x509.DNSName(a) for a in AUTHORITIES]), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    ca_path = directory / "ca.pem"
    ca_path.write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    key_pem = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    return ca_path, key_pem, cert.public_bytes(serialization.Encoding.PEM)


@dataclass
class Record:
    """What the fake robot saw."""

    auth: int = 0
    takes: int = 0
    retains: int = 0
    returns: int = 0
    state_calls: int = 0
    image_calls: int = 0
    commands: list[tuple[float, robot_command_pb2.RobotCommandRequest]] = field(default_factory=list)
    fail_state: bool = False
    fail_image: bool = False
    estopped: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock)


def _ok(response: Any, request: Any) -> Any:
    response.header.request_header.CopyFrom(request.header)
    now = time.time_ns()
    for ts in (response.header.request_received_timestamp, response.header.response_timestamp):
        ts.seconds, ts.nanos = now // 1_000_000_000, now % 1_000_000_000
    response.header.error.code = header_pb2.CommonError.CODE_OK
    return response


def _jpeg() -> bytes:
    rng = np.random.default_rng(0)
    sink = io.BytesIO()
    Image.fromarray(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)).save(sink, format="JPEG")
    return sink.getvalue()


def robot_state(t_s: float) -> robot_state_pb2.RobotState:
    """A walking Spot's state (deterministic in ``t_s``); yaw 90° in odom, 0.6 m/s forward."""
    state = robot_state_pb2.RobotState()
    ks = state.kinematic_state
    ks.acquisition_timestamp.seconds = int(t_s)
    for k, (leg, j) in enumerate((leg, j) for leg in LEGS for j in ("hx", "hy", "kn")):
        js = ks.joint_states.add()
        js.name = f"{leg}.{j}"
        js.position.value = 0.1 * k + 0.01 * np.sin(t_s)
        js.velocity.value = 0.02 * k
        js.load.value = 1.0 + k
    ks.velocity_of_body_in_odom.linear.y = 0.6  # odom frame: the body faces +y
    snapshot = ks.transforms_snapshot
    snapshot.child_to_parent_edge_map["odom"].parent_frame_name = ""
    body = snapshot.child_to_parent_edge_map["body"]
    body.parent_frame_name = "odom"
    body.parent_tform_child.rotation.w = float(np.cos(np.pi / 4))
    body.parent_tform_child.rotation.z = float(np.sin(np.pi / 4))
    for i in range(4):
        foot = state.foot_state.add()
        foot.foot_position_rt_body.x = 0.3 if i < 2 else -0.3
        foot.foot_position_rt_body.z = -0.5
        foot.contact = robot_state_pb2.FootState.CONTACT_MADE
        foot.terrain.ground_mu_est = 0.7
        foot.terrain.frame_name = "odom"
        foot.terrain.foot_slip_velocity_rt_frame.x = 0.03 * (i + 1)
        foot.terrain.foot_slip_distance_rt_frame.y = 0.001 * i
    state.power_state.motor_power_state = robot_state_pb2.PowerState.STATE_ON
    return state


class FakeSpot:
    """The servicers and the TLS server (``port`` after :meth:`start`)."""

    def __init__(self, directory: Path) -> None:
        self.record = Record()
        self.ca_path, key, cert = make_tls(directory)
        self.server = grpc.server(futures.ThreadPoolExecutor(max_workers=8))
        rec = self.record
        jpeg = _jpeg()
        t0 = time.monotonic()

        class Auth(auth_service_pb2_grpc.AuthServiceServicer):  # type: ignore[misc]
            def GetAuthToken(self, request: Any, context: Any) -> Any:
                ok = request.username == USER and request.password == PASSWORD
                rec.auth += ok
                status = (
                    auth_pb2.GetAuthTokenResponse.STATUS_OK
                    if ok
                    else (auth_pb2.GetAuthTokenResponse.STATUS_INVALID_LOGIN)
                )
                return _ok(auth_pb2.GetAuthTokenResponse(status=status, token="fake-token"), request)

        def entry(name: str) -> directory_pb2.ServiceEntry:
            return directory_pb2.ServiceEntry(name=name, type=SERVICES[name], authority="api.spot.robot")

        class Directory(directory_service_pb2_grpc.DirectoryServiceServicer):  # type: ignore[misc]
            def ListServiceEntries(self, request: Any, context: Any) -> Any:
                resp = directory_pb2.ListServiceEntriesResponse(service_entries=[entry(n) for n in SERVICES])
                return _ok(resp, request)

            def GetServiceEntry(self, request: Any, context: Any) -> Any:
                resp = directory_pb2.GetServiceEntryResponse()
                if request.service_name in SERVICES:
                    resp.status = directory_pb2.GetServiceEntryResponse.STATUS_OK
                    resp.service_entry.CopyFrom(entry(request.service_name))
                else:
                    resp.status = directory_pb2.GetServiceEntryResponse.STATUS_NONEXISTENT_SERVICE
                return _ok(resp, request)

        class TimeSync(time_sync_service_pb2_grpc.TimeSyncServiceServicer):  # type: ignore[misc]
            def TimeSyncUpdate(self, request: Any, context: Any) -> Any:
                resp = time_sync_pb2.TimeSyncUpdateResponse(clock_identifier="fake-spot-clock")
                resp.state.status = time_sync_pb2.TimeSyncState.STATUS_OK
                resp.state.best_estimate.clock_skew.seconds = 0
                resp.state.best_estimate.round_trip_time.nanos = 100_000
                return _ok(resp, request)

        def lease(resource: str) -> lease_pb2.Lease:
            return lease_pb2.Lease(resource=resource or "body", epoch="fake-epoch", sequence=[1])

        class Lease(lease_service_pb2_grpc.LeaseServiceServicer):  # type: ignore[misc]
            def TakeLease(self, request: Any, context: Any) -> Any:
                rec.takes += 1
                resp = lease_pb2.TakeLeaseResponse(status=lease_pb2.TakeLeaseResponse.STATUS_OK)
                resp.lease.CopyFrom(lease(request.resource))
                return _ok(resp, request)

            def AcquireLease(self, request: Any, context: Any) -> Any:
                resp = lease_pb2.AcquireLeaseResponse(status=lease_pb2.AcquireLeaseResponse.STATUS_OK)
                resp.lease.CopyFrom(lease(request.resource))
                return _ok(resp, request)

            def RetainLease(self, request: Any, context: Any) -> Any:
                rec.retains += 1
                resp = lease_pb2.RetainLeaseResponse()
                resp.lease_use_result.status = lease_pb2.LeaseUseResult.STATUS_OK
                resp.lease_use_result.attempted_lease.CopyFrom(request.lease)
                return _ok(resp, request)

            def ReturnLease(self, request: Any, context: Any) -> Any:
                rec.returns += 1
                resp = lease_pb2.ReturnLeaseResponse(status=lease_pb2.ReturnLeaseResponse.STATUS_OK)
                return _ok(resp, request)

            def ListLeases(self, request: Any, context: Any) -> Any:
                return _ok(lease_pb2.ListLeasesResponse(), request)

        class Estop(estop_service_pb2_grpc.EstopServiceServicer):  # type: ignore[misc]
            def GetEstopSystemStatus(self, request: Any, context: Any) -> Any:
                resp = estop_pb2.GetEstopSystemStatusResponse()
                resp.status.stop_level = (
                    estop_pb2.ESTOP_LEVEL_CUT if rec.estopped else estop_pb2.ESTOP_LEVEL_NONE
                )
                return _ok(resp, request)

        class State(robot_state_service_pb2_grpc.RobotStateServiceServicer):  # type: ignore[misc]
            def GetRobotState(self, request: Any, context: Any) -> Any:
                rec.state_calls += 1
                if rec.fail_state:
                    context.abort(grpc.StatusCode.UNAVAILABLE, "state service down (test)")
                resp = robot_state_pb2.RobotStateResponse()
                resp.robot_state.CopyFrom(robot_state(time.monotonic() - t0))
                return _ok(resp, request)

        class Images(image_service_pb2_grpc.ImageServiceServicer):  # type: ignore[misc]
            def GetImage(self, request: Any, context: Any) -> Any:
                rec.image_calls += 1
                if rec.fail_image:
                    context.abort(grpc.StatusCode.UNAVAILABLE, "camera down (test)")
                resp = image_pb2.GetImageResponse()
                for req in request.image_requests:
                    r = resp.image_responses.add()
                    r.status = image_pb2.ImageResponse.STATUS_OK
                    r.source.name = req.image_source_name
                    r.shot.image.format = image_pb2.Image.FORMAT_JPEG
                    r.shot.image.rows, r.shot.image.cols = 48, 64
                    r.shot.image.data = jpeg
                return _ok(resp, request)

        class Command(robot_command_service_pb2_grpc.RobotCommandServiceServicer):  # type: ignore[misc]
            def RobotCommand(self, request: Any, context: Any) -> Any:
                with rec.lock:
                    rec.commands.append((time.time(), request))
                resp = robot_command_pb2.RobotCommandResponse(
                    status=robot_command_pb2.RobotCommandResponse.STATUS_OK,
                    robot_command_id=len(rec.commands),
                )
                return _ok(resp, request)

        auth_service_pb2_grpc.add_AuthServiceServicer_to_server(Auth(), self.server)
        directory_service_pb2_grpc.add_DirectoryServiceServicer_to_server(Directory(), self.server)
        time_sync_service_pb2_grpc.add_TimeSyncServiceServicer_to_server(TimeSync(), self.server)
        lease_service_pb2_grpc.add_LeaseServiceServicer_to_server(Lease(), self.server)
        estop_service_pb2_grpc.add_EstopServiceServicer_to_server(Estop(), self.server)
        robot_state_service_pb2_grpc.add_RobotStateServiceServicer_to_server(State(), self.server)
        image_service_pb2_grpc.add_ImageServiceServicer_to_server(Images(), self.server)
        robot_command_service_pb2_grpc.add_RobotCommandServiceServicer_to_server(Command(), self.server)
        creds = grpc.ssl_server_credentials([(key, cert)])
        self.port = self.server.add_secure_port("127.0.0.1:0", creds)

    def start(self) -> FakeSpot:
        """Serve."""
        self.server.start()
        return self

    def stop(self) -> None:
        """Shut down."""
        self.server.stop(grace=0.5)
