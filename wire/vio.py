"""The companion's MAVLink contract: commands it answers and the telemetry it sends.

The companion is component 197 (MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY) of the vehicle's
system. Ground stations reach it through the autopilot, which forwards messages addressed
to component 197 from the GCS link to the onboard link (PX4's MAVLink forwarding).

Commands (COMMAND_LONG, ``target_component`` 197; the answer is a COMMAND_ACK from 197):

- :data:`MAV_CMD_VSLAM_INIT` (MAV_CMD_USER_1, 31010): start the paper's initialisation
  (first view, a small climb commanded by the companion, second view, map).
  ``param1``: climb [m] (0 or NaN: the companion's default). ACCEPTED when the procedure
  starts, DENIED (with a STATUSTEXT saying why) when it cannot (not airborne, already
  initialising), TEMPORARILY_REJECTED while a reset is in progress.
- :data:`MAV_CMD_VSLAM_RESET` (MAV_CMD_USER_2, 31011): drop the map and the EKF's scale
  and start over (re-initialisation follows at once when airborne). ACCEPTED or DENIED.

The companion's missions use the INT mission protocol with ``target_component`` 197
(MISSION_COUNT / MISSION_REQUEST_INT / MISSION_ITEM_INT of MAV_CMD_NAV_WAYPOINT in
MAV_FRAME_LOCAL_NED: x, y [m * 1e4], z [m], param1 hold [s]). MAV_CMD_MISSION_START to 197
starts them; MAV_CMD_NAV_LOITER_UNLIM (17) to 197 stops streaming setpoints (the autopilot
then holds).

Telemetry (NAMED_VALUE_FLOAT from component 197, ``time_boot_ms`` on the autopilot's clock,
at :data:`STATUS_RATE_HZ`); the autopilot relays it to the GCS link and its tlog:
"""

from __future__ import annotations

MAV_COMP_ID_VIO = 197
MAV_CMD_VSLAM_INIT = 31010
MAV_CMD_VSLAM_RESET = 31011
STATUS_RATE_HZ = 4.0

#: ``--vision-msg`` of the companion: VISION_POSITION_ESTIMATE, ODOMETRY (#331), or both.
VISION_MSG_CHOICES = ("vpe", "odometry", "both")
#: The companion's ODOMETRY (PX4's external-vision conventions; :mod:`companion.odometry`):
#: pose in MAV_FRAME_LOCAL_NED (the map is aligned to the autopilot's NED), velocity frame
#: MAV_FRAME_BODY_FRD, estimator MAV_ESTIMATOR_TYPE_VIO.
ODOMETRY_FRAME_ID = 1  # MAV_FRAME_LOCAL_NED
ODOMETRY_CHILD_FRAME_ID = 12  # MAV_FRAME_BODY_FRD
ODOMETRY_ESTIMATOR_TYPE = 3  # MAV_ESTIMATOR_TYPE_VIO

#: NAMED_VALUE_FLOAT name -> meaning (names are at most 10 characters).
NAMED_VALUES: dict[str, str] = {
    "VS_STATE": "tracker state: 0 not initialised, 1 initialising, 2 tracking, 3 lost",
    "VS_QUAL": "tracking quality: 0 good, 1 poor, 2 lost (-1 not initialised)",
    "VS_FEAT": "map points tracked in the last frame",
    "VS_KF": "keyframes in the map",
    "VS_PTS": "map points in the map",
    "VS_RATE": "frames processed per second [Hz]",
    "VS_RESETS": "VISION_POSITION_ESTIMATE / ODOMETRY reset_counter (re-initialisations)",
    "EKF_SCALE": "visual scale lambda [map units / m]",
    "EKF_SVAR": "variance of lambda [(map units / m)^2]",
    "EKF_BIAS": "pressure-height bias b [m]",
    "EKF_BVAR": "variance of b [m^2]",
    "EKF_HGT": "height p_z above the VSLAM origin [m, up]",
    "EKF_ABIAS": "residual vertical accelerometer bias beta [m/s^2, up]",
    "EKF_CONV": "scale converged: 1 yes, 0 no",
}

#: NAMED_VALUE_FLOAT names sent only when the companion runs what they report.
OPTIONAL_NAMED_VALUES: dict[str, str] = {
    "VS_DT_MS": "camera time offset found in flight (--time-offset-est) [ms, > 0: stamps "
                "late], 0 until found",
}

#: VS_STATE values by tracker state name.
VS_STATE_CODES: dict[str, int] = {
    "not_initialised": 0, "initialising": 1, "tracking": 2, "lost": 3}
#: VS_QUAL values by tracking quality name.
VS_QUAL_CODES: dict[str, int] = {"good": 0, "poor": 1, "lost": 2}

__doc__ += "\n".join(f"- ``{k}``: {v}"
                     for k, v in (NAMED_VALUES | OPTIONAL_NAMED_VALUES).items()) + "\n"
