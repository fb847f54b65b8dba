"""Outrider's MAVLink dialect: ``outrider.xml`` (common.xml plus the payload's messages).

``outrider.py`` beside this file is the Python module pymavlink's mavgen generates from it; it
is committed, and ``tests/gcs/wire/test_dialect.py`` regenerates it and checks the two are
identical. After editing the XML, regenerate with::

    python -m gcs.wire.dialect

Use the module directly (``from gcs.wire.dialect import outrider``: ``outrider.MAVLink``,
``outrider.MAVLINK_MSG_ID_OUTRIDER_FOOTPRINT``, ...) or, for pymavlink's ``mavutil``, call
:func:`register_with_mavutil` and open connections with ``dialect="outrider"``.
"""

from __future__ import annotations

import contextlib
import io
import sys
from pathlib import Path
from types import ModuleType

__all__ = ["DIALECT_NAME", "DIALECT_XML", "GENERATED_MODULE", "generate", "register_with_mavutil"]

DIALECT_NAME = "outrider"
HERE = Path(__file__).resolve().parent
DIALECT_XML = HERE / f"{DIALECT_NAME}.xml"
GENERATED_MODULE = HERE / f"{DIALECT_NAME}.py"


def generate(output: Path = GENERATED_MODULE, *, xml: Path = DIALECT_XML) -> Path:
    """Run pymavlink's mavgen (Python 3, MAVLink 2 wire protocol) on ``xml`` into ``output``.

    The generated module's ``DIALECT`` constant is the output file's stem, so write to a file
    named ``outrider.py`` (in any folder) to get a byte-identical result.
    """
    from pymavlink.generator import mavgen

    opts = mavgen.Opts(str(output), wire_protocol="2.0", language="Python3", validate=True)
    chatter = io.StringIO()
    with contextlib.redirect_stdout(chatter):
        ok = mavgen.mavgen(opts, [str(xml)])
    if not ok or not output.exists():
        raise RuntimeError(f"mavgen failed on {xml}:\n{chatter.getvalue()}")
    return output


def register_with_mavutil() -> ModuleType:
    """Make ``mavutil.mavlink_connection(..., dialect="outrider")`` (and ``mavutil.set_dialect``)
    find this dialect; returns the module.

    mavutil's dialect is process-wide. mavutil looks under ``dialects.v20`` only when the
    environment has ``MAVLINK20`` set (else ``dialects.v10``); the module is registered under
    both, and it always speaks MAVLink 2 -- set ``MAVLINK20=1`` so that mavutil's own
    MAVLink 2 logic (e.g. mavwp's mission_type) agrees.
    """
    import importlib

    from gcs.wire.dialect import outrider  # heavy: the generated module (~0.3 s)

    for wire in ("v10", "v20"):
        package = importlib.import_module(f"pymavlink.dialects.{wire}")
        sys.modules.setdefault(f"pymavlink.dialects.{wire}.{DIALECT_NAME}", outrider)
        setattr(package, DIALECT_NAME, outrider)
    return outrider


if __name__ == "__main__":  # pragma: no cover
    print(generate())
