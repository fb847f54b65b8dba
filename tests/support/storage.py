"""Small file systems for the storage-fault tests: a sized tmpfs (a real "no space left on
device", where this process may mount) and a filler that takes its free space."""

from __future__ import annotations

import contextlib
import errno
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


def fill(fs: Path) -> Path:
    """Take all the free space of ``fs`` (1 MiB writes until "no space left", while whatever
    else writes there goes on writing); the filler file: delete it to give the space back."""
    filler = fs / f"filler-{uuid.uuid4().hex}"
    chunk = b"\0" * (1 << 20)
    with open(filler, "wb", buffering=0) as f:
        try:
            while True:
                f.write(chunk)
        except OSError as exc:
            if exc.errno != errno.ENOSPC:
                raise
        try:  # the last partial chunk's bytes too
            f.write(b"\0" * (os.statvfs(fs).f_bavail * os.statvfs(fs).f_frsize))
        except OSError as exc:
            if exc.errno != errno.ENOSPC:
                raise
    return filler
