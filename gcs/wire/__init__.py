"""The MAVLink wire format the GCS and the simulator share."""
