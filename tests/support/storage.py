"""Small file systems for the storage-fault tests: a sized tmpfs (a real "no space left on
device", where this process may mount) and a filler that takes its free space."""

from __future__ import annotations

import contextlib
import os
import subprocess
import uuid
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def mounted_tmpfs(root: Path, size: str) -> Iterator[Path | None]:
    """A tmpfs of ``size`` (``mount -o size=``) at ``root``, or None where this process may
    not mount one (not root, no CAP_SYS_ADMIN); unmounted after."""
    root.mkdir(parents=True, exist_ok=True)
    try:
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(root)],
            capture_output=True, text=True,
        )  # fmt: skip
        mounted = done.returncode == 0
    except OSError:  # no mount(8) here
        mounted = False
    if not mounted:
        yield None
        return
    try:
        yield root
    finally:
        subprocess.run(["umount", "-l", str(root)], capture_output=True)


def fill(fs: Path, leave: int = 16 << 10) -> Path:
    """Take the free space of ``fs`` but ``leave`` bytes; the filler file (delete it to give
    the space back)."""
    st = os.statvfs(fs)
    filler = fs / f"filler-{uuid.uuid4().hex}"
    filler.write_bytes(b"\0" * max(0, st.f_bavail * st.f_frsize - leave))
    return filler
