"""The ground-control process: mission controller, MAVLink link layer, logs, view, CLI."""
