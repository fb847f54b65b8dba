"""The simulated autopilots: vehicles that speak MAVLink like ArduPilot or PX4 SITL."""
