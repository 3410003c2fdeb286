"""Silence what C code prints around one block: PyBullet's banner.

PyBullet prints with C's stdio, which Python's ``contextlib.redirect_stdout`` / ``redirect_stderr`` cannot catch:
``import pybullet`` writes "pybullet build time: ..." to standard error (once per process), and connecting a client
with empty options writes "argv[0]=" to standard output (once per env). ``c_output_silenced`` points the chosen file
descriptors at /dev/null for the block and back after it. ``envs.sim`` imports pybullet and connects its clients
through it alone, with each block silencing only the stream its banner goes to: standard error only around the
import (where an error is an ImportError, which propagates and is printed after the block), standard output only
around the connect (PyBullet's errors and warnings, on standard error, still show). An exception raised in the
block propagates as it is, the descriptors restored first.

Anything else written to a silenced descriptor during a block (a few milliseconds) is lost too, e.g. one redraw of a
progress bar by its thread. Python's own buffered output is flushed to the real streams before the block.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from typing import Iterator

STDOUT_FD, STDERR_FD = 1, 2

try:
    _LIBC = ctypes.CDLL(None)  # the C library the process runs with (its stdio buffers)
except (OSError, TypeError):  # not reachable this way (e.g. Windows)
    _LIBC = None


def _flush_c_stdio() -> None:
    """Flush C's stdio buffers: a printf made in the block must reach /dev/null, not the restored descriptor."""
    if _LIBC is not None:
        _LIBC.fflush(None)


def _flush_python() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, ValueError, OSError):  # no stream, or a closed one
            pass


@contextlib.contextmanager
def c_output_silenced(stdout: bool = True, stderr: bool = False) -> Iterator[None]:
    """Point file descriptor 1 (``stdout``) and/or 2 (``stderr``) at /dev/null for the block; exceptions propagate.
    Where a descriptor cannot be redirected (none open, no /dev/null), the block runs with it as it is."""
    fds = [fd for fd, wanted in ((STDOUT_FD, stdout), (STDERR_FD, stderr)) if wanted]
    _flush_python()
    _flush_c_stdio()
    saved: dict[int, int] = {}
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
    except OSError:
        devnull = None
    try:
        if devnull is not None:
            for fd in fds:
                try:
                    copy = os.dup(fd)
                except OSError:  # not open: nothing to silence
                    continue
                saved[fd] = copy
                os.dup2(devnull, fd)
            os.close(devnull)
        yield
    finally:
        if saved:
            _flush_c_stdio()
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)
