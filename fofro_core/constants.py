"""Numbers the whole project agrees on, each defined once (DESIGN.md, "Processes and links").

Periods, the vehicle's MAVLink identity, the default ports and addresses, the default geodetic
origin and the magic numbers of the MAVLink commands the vehicle honours. A value that only
one module uses stays in that module.
"""

from __future__ import annotations

# -- time ----------------------------------------------------------------------------------
DT_S = 0.001  # the control and plant period: Section VI integrates with RK4 at 1 ms
DT_US = 1000  # the same period in integer µs, the unit of ODOMETRY's time_usec

# -- rotor telemetry (sim → FC) ------------------------------------------------------------
ESC_PERIOD_US = 10_000  # ESC_STATUS every 10 ms of vehicle time: 100 Hz
ESC_RPM_PER_SPEED_UNIT = 1000  # ESC_STATUS.rpm carries Ω in thousandths of the airframe's unit

# -- MAVLink identity ------------------------------------------------------------------------
VEHICLE_SYSTEM_ID = 1
VEHICLE_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1
FORCE_DISARM_MAGIC = 21196  # param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces a disarm in the air (PX4)
STATUSTEXT_CHUNK_BYTES = 50  # STATUSTEXT.text; a longer text goes in chunks with an id

# -- ports and addresses -------------------------------------------------------------------
LOCALHOST = "127.0.0.1"
SIM_PORT = 4560  # the simulator port PX4 SITL uses, here over UDP
FC_GCS_BIND_PORT = 14580  # where the FC's GCS link listens
QGC_PORT = 14550  # where QGroundControl and MAVProxy listen
MAVSDK_PORT = 14540  # where MAVSDK-style APIs listen
FOXGLOVE_PORT = 8765  # the live Foxglove WebSocket view (Foxglove's usual port), TCP on LOCALHOST
GCS_OUTPUTS: tuple[tuple[str, int], ...] = ((LOCALHOST, QGC_PORT), (LOCALHOST, MAVSDK_PORT))

# -- the local frame's geodetic origin -------------------------------------------------------
DEFAULT_ORIGIN = (47.397742, 8.545594, 488.0)  # lat deg, lon deg, alt m: PX4 SITL's default home
