"""Mission files shipped with Outrider (TOML), installed with the package.

``mission_path("default")`` -> the path of ``missions/default.toml``;
``experiment_path("coordination")`` -> ``missions/experiments/coordination.toml``.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["experiment_names", "experiment_path", "mission_path"]


def _root() -> Path:
    return Path(str(resources.files(__name__)))


def mission_path(name: str) -> Path:
    return _root() / f"{name}.toml"


def experiment_path(name: str) -> Path:
    return _root() / "experiments" / f"{name}.toml"


def experiment_names() -> list[str]:
    return sorted(p.stem for p in (_root() / "experiments").glob("*.toml"))
