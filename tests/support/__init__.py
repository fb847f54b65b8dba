"""Helpers the tests share (lockstep simulators, a plain pymavlink GCS, mission logs)."""
