"""Simulated vehicles and the demo: what the tests and `uav-search demo` fly instead of a drone.

- `vehicle`: `SimulatedVehicle`, in process, with the model's move noise and fault hooks.
- `px4_like`: a PX4-like vehicle speaking MAVLink (pymavlink), for the real MAVSDK core.
- `airspace`: a team's vehicles' collision avoidance (a move into another's cell is held).
- `demo`: the service, a simulated vehicle and an agent, flown until the target is found.

Nothing here ships to the drone: `drone_agent` never imports it at module level.
"""
