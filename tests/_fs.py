"""Real file-system faults for the tests: a small tmpfs (needs root) to fill up, or to
remount read-only. Tests that cannot mount skip with the reason."""

from __future__ import annotations

import errno
import subprocess
from pathlib import Path

import pytest


class Tmpfs:
    """A tmpfs of `size` mounted on `where` (created); ``options`` are added to the mount's."""

    def __init__(self, where: Path, size: str, options: str = "") -> None:
        self.path = where
        where.mkdir(parents=True, exist_ok=True)
        opts = f"size={size}" + (f",{options}" if options else "")
        res = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(where)],
                             capture_output=True, text=True)
        if res.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here ({res.stderr.strip() or 'not root'})")

    def remount(self, options: str) -> None:
        subprocess.run(["mount", "-o", f"remount,{options}", str(self.path)], check=True)

    def unmount(self) -> None:
        subprocess.run(["umount", "-l", str(self.path)], check=False)

    def __enter__(self) -> Path:
        return self.path

    def __exit__(self, *exc: object) -> None:
        self.unmount()


def fill(directory: Path) -> Path:
    """Write a file in `directory` until the file system refuses one more byte."""
    filler = directory / "filler"
    with open(filler, "wb", buffering=0) as fh:
        for size in (65536, 4096, 512, 1):
            while True:
                try:
                    fh.write(b"\0" * size)
                except OSError as exc:
                    assert exc.errno == errno.ENOSPC
                    break
    return filler
