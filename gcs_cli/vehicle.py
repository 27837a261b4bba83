"""A MAVSDK-style ground-station library over one MAVLink link: the facade.

:class:`Vehicle` is MAVSDK's ``System``: one :class:`~gcs_cli.connection.Connection` and
one object per capability on it, each in its own module,

- ``vehicle.telemetry`` (:mod:`gcs_cli.telemetry`): status (mode, armed, landed,
  position, battery, health, the companion's VSLAM and EKF state), home, status texts;
- ``vehicle.action`` (:mod:`gcs_cli.action`): arm, disarm, take-off, land, return to
  launch, flight mode, go to a local NED position;
- ``vehicle.mission`` (:mod:`gcs_cli.mission`): upload, download, clear and start on the
  autopilot (component 1);
- ``vehicle.param`` (:mod:`gcs_cli.param`): list, get and set (PX4's bytewise integers);
- ``vehicle.vslam`` (:mod:`gcs_cli.vslam`): the companion's VSLAM init and reset commands,
  its status, and its waypoints (``vehicle.vslam.waypoints``, component 197);
- :meth:`Vehicle.recorder` (:mod:`gcs_cli.recorder`): the link's traffic to a ``.tlog``.

Each operation waits for the vehicle's acknowledgement and then for the vehicle state it
should cause. A refusal or a timeout raises a :class:`VehicleError` subclass
(``ActionError``, ``MissionError``, ``ParamError``, ``VslamError``, ``TelemetryError``,
``LinkError``) carrying a :class:`Result`, a message and the vehicle's own reason (the
STATUSTEXT it sent). Nothing here prints or exits. Positions are local NED [m] with the
autopilot's origin; the home position is latitude/longitude [deg] and altitude AMSL [m].

This module also re-exports every public name of the capability modules, so that
``from gcs_cli.vehicle import Connection, Action, Param, ...`` keeps working.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from gcs_cli.action import Action, ActionError, ActionReport
from gcs_cli.connection import (
    AUTOPILOT_COMPID,
    GCS_COMPID,
    GCS_SYSID,
    MAV_COMP_ID_VIO,
    REASON_WAIT_S,
    RESEND_S,
    CommandAck,
    Connection,
    LinkError,
    M,
    NamedValue,
    Result,
    StatusText,
    VehicleError,
    armed_of,
    check_ack,
    mav_result_name,
    mode_of,
    ned_of,
    normalize_url,
)
from gcs_cli.mission import (
    MISSION_RETRIES,
    Mission,
    MissionError,
    MissionReport,
    item_of_msg,
    item_to_int_fields,
)
from gcs_cli.param import (
    INT_PARAM_TYPES,
    Param,
    ParamError,
    ParamValue,
    decode_param,
    encode_param,
)
from gcs_cli.recorder import Recorder, RecordSummary
from gcs_cli.telemetry import (
    LANDED_STATES,
    VS_QUAL_NAMES,
    VS_STATE_NAMES,
    Battery,
    Health,
    Home,
    Telemetry,
    TelemetryError,
    VehicleStatus,
    VslamStatus,
)
from gcs_cli.vslam import Vslam, VslamError, VslamReport

__all__ = [
    "AUTOPILOT_COMPID", "GCS_COMPID", "GCS_SYSID", "INT_PARAM_TYPES", "LANDED_STATES",
    "MAV_COMP_ID_VIO", "MISSION_RETRIES", "REASON_WAIT_S", "RESEND_S", "VS_QUAL_NAMES",
    "VS_STATE_NAMES", "M",
    "Action", "ActionError", "ActionReport", "Battery", "CommandAck", "Connection", "Health",
    "Home", "LinkError", "Mission", "MissionError", "MissionReport", "NamedValue", "Param",
    "ParamError", "ParamValue", "RecordSummary", "Recorder", "Result", "StatusText",
    "Telemetry", "TelemetryError", "Vehicle", "VehicleError", "VehicleStatus", "Vslam",
    "VslamError", "VslamReport", "VslamStatus",
    "armed_of", "check_ack", "decode_param", "encode_param", "item_of_msg",
    "item_to_int_fields", "mav_result_name", "mode_of", "ned_of", "normalize_url",
]


class Vehicle:
    """One vehicle (system ``sysid``) on one link, with a capability object per plugin.

    ``Vehicle(url, sysid, signing_key=...)`` opens the link (:class:`Connection`'s
    arguments; LinkError when it cannot); :meth:`on` wraps a Connection already open. The
    capabilities share that connection, and so its caches (last HEARTBEAT, messages by
    type, status texts, the companion's values). Close it with :meth:`close` or ``with``.
    """

    def __init__(self, url: str, sysid: int = 1, *, gcs_sysid: int = GCS_SYSID,
                 gcs_compid: int = GCS_COMPID, heartbeat_period_s: float = 1.0,
                 signing_key: bytes | None = None, link: Any = None) -> None:
        self._attach(Connection(url, sysid, gcs_sysid=gcs_sysid, gcs_compid=gcs_compid,
                                heartbeat_period_s=heartbeat_period_s,
                                signing_key=signing_key, link=link))

    @classmethod
    def on(cls, conn: Connection) -> Vehicle:
        """A Vehicle over ``conn`` (closing the Vehicle closes ``conn``)."""
        v = cls.__new__(cls)
        v._attach(conn)
        return v

    def _attach(self, conn: Connection) -> None:
        self.connection = conn
        self.telemetry = Telemetry(conn)
        self.action = Action(conn)
        self.mission = Mission(conn)
        self.param = Param(conn)
        self.vslam = Vslam(conn)

    @property
    def sysid(self) -> int:
        """The vehicle's MAVLink system id."""
        return self.connection.sysid

    def wait_vehicle(self, timeout_s: float = 5.0) -> Any:
        """The autopilot's HEARTBEAT, waiting up to ``timeout_s`` [s] for the first one
        (LinkError NO_VEHICLE when none comes): MAVSDK's connection state."""
        return self.connection.wait_vehicle(timeout_s)

    def recorder(self, path: str | Path) -> Recorder:
        """A :class:`Recorder` of this link's traffic to the ``.tlog`` at ``path``
        (not started)."""
        return Recorder(self.connection, Path(path))

    def close(self) -> None:
        """Close the link."""
        self.connection.close()

    def __enter__(self) -> Vehicle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
