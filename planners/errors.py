"""The project's error classes: one place, each subclassing the builtin it refines."""

from __future__ import annotations


class OutriderError(Exception):
    """Base class of every error Outrider raises on purpose."""


class ValidationError(OutriderError, ValueError):
    """A value given by a user (parameter, mission key, CLI argument) is invalid."""


class GridError(OutriderError, ValueError):
    """A grid is ill-formed, or a coordinate lies outside it where that is not allowed."""


class TerrainFileError(OutriderError, ValueError):
    """A terrain source (OSM file, download) cannot be turned into a terrain map.

    The message always names the file (or query) and says what is wrong with it.
    """

    def __init__(self, source: str, problem: str) -> None:
        self.source = source
        self.problem = problem
        super().__init__(f"{source}: {problem}")
