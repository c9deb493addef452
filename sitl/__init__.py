"""The simulated vehicle: dynamics, autopilot modes, MAVLink endpoint, depth camera.

Filled in by the SITL issue. It may import `mapping` (world geometry), never `companion`
or `planners`; its physics takes time as an argument and does no I/O.
"""
