"""The bundled simulator: ground truth, kinematic vehicles, MAVLink vehicles, lockstep fleet."""
