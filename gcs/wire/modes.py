"""PX4's ``custom_mode`` encoding (``px4_custom_mode.h``): the main mode in byte 2, the sub mode
in byte 3 of the HEARTBEAT's ``custom_mode``. Shared by the GCS's mode tables and the
simulator's PX4 (each keeps its own table of modes: the simulator's is the GCS's test oracle)."""

from __future__ import annotations

__all__ = ["px4_custom_mode", "px4_main_sub"]


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """``custom_mode`` of the PX4 union for a main/sub mode pair."""
    if not (0 <= main_mode <= 255 and 0 <= sub_mode <= 255):
        raise ValueError(f"PX4 main/sub modes are bytes, got {main_mode}/{sub_mode}")
    return (main_mode << 16) | (sub_mode << 24)


def px4_main_sub(custom_mode: int) -> tuple[int, int]:
    """(main_mode, sub_mode) of a PX4 ``custom_mode``."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
