"""The drone agent: flies the planner's actions on a PX4 vehicle, safely.

Runs on the drone's companion computer (a 64-bit Raspberry Pi OS) with the
`agent` extra only: `mavsdk` 4.x and `websockets`, never numba or the planner.

- `grid`: cells of the search model <-> the vehicle's local NED frame, the geofence.
- `vehicle`: the `Vehicle` protocol and `SimulatedVehicle` (the model's move noise).
- `mavsdk_vehicle`: `MavsdkVehicle`, the only module that imports `mavsdk`.
- `detectors`: simulated, file-driven, and the camera hook.
- `link`: the websocket client of the service's drone link (resend by seq, de-dup).
- `agent`: the mission loop, its failsafes and its watchdog.
- `fake_px4`: a PX4-like vehicle on MAVLink (pymavlink), for tests and the demo.

Importing this package is cheap: nothing heavy is imported here.
"""
