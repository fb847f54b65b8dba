"""The live GCS: the controller flying real MAVLink vehicles."""
