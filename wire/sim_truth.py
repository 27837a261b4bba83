"""The simulator's ground truth on the HIL link, as it stands in a tlog.

PX4's simulators send HIL_STATE_QUATERNION, whose position is quantised (latitude and
longitude in 1e-7 deg, 11 mm; altitude in mm, velocity in cm/s): too coarse for a hover
whose error is a millimetre. PX4 logs its simulator's truth at float precision as the
``vehicle_local_position_groundtruth`` topic; this SITL's counterpart in a MAVLink log is
sent by the simulator (component :data:`SIM_COMPID` of the vehicle's system) beside
HIL_STATE_QUATERNION, and the autopilot writes everything the simulator sends to its
tlog (it forwards none of it to the ground links):

- LOCAL_POSITION_NED from :data:`SIM_COMPID`, at the truth rate: the body's true position
  [m] and velocity [m/s], NED, in the world's local frame (the frame of ``truth.npz``),
  ``time_boot_ms`` on the sim clock;
- DEBUG_VECT named :data:`CAMERA_ARM_NAME`, once per second of sim time: the camera's
  true centre on the body [m, FRD] (``x``, ``y``, ``z``), the drawn mounting of the
  realistic world (zero for the ideal camera). What the map measures is the camera's
  motion, so the scale's truth needs it.

A reader takes these where they are and falls back on HIL_STATE_QUATERNION where not
(a log of another simulator).
"""

from __future__ import annotations

#: the simulator's MAVLink component on the vehicle's system (the HIL link's source)
SIM_COMPID = 51
#: DEBUG_VECT name of the camera's true lever arm [m, FRD] (at most 10 characters)
CAMERA_ARM_NAME = "CAM_ARM"
#: how often the lever arm is repeated [s of sim time] (a log cut anywhere still has it)
CAMERA_ARM_PERIOD_S = 1.0
