"""The drone agent: flies the planner's actions on a PX4 vehicle, safely.

Runs on the drone's companion computer (a 64-bit Raspberry Pi OS) with the
`agent` extra only: `mavsdk` 4.x and `websockets`, never numba or the planner.

- `grid`: cells of the search model <-> the vehicle's local NED frame, the geofence.
- `vehicle`: the `Vehicle` protocol, its status and errors.
- `mavsdk_vehicle`: `MavsdkVehicle`, the only module that imports `mavsdk`.
- `detectors`: simulated, file-driven, and the camera hook.
- `link`: the websocket client of the service's drone link (resend by seq, de-dup).
- `team`: a drone's index in a team mission (`--drone`).
- `agent`: the mission loop, its failsafes and its watchdog.

Simulated vehicles (in process, and PX4-like on MAVLink) and the demo live in
`simulation`, which is not part of what flies.

Importing this package is cheap: nothing heavy is imported here.
"""
