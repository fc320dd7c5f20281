"""Warp's runtime, initialised once without what it writes to a terminal that is not ours to write.

`wp.init` prints a greeting of several lines on stdout (version, toolkit, devices, cache) into
the output of `mjdefgrasp eval`, and where no CUDA driver is installed Warp's native library
writes a warning about it to stderr (file descriptor 2, past `sys.stderr`), in front of the one
line a bad input gets. This backend says itself what runs where (`warp.resolve_device`, the CPU
fallback of `--backend auto`), so that warning is dropped; every other line Warp writes while it
initialises is passed on. Warp's later log lines (one per kernel module it loads or compiles,
which tell a first CUDA run's minutes of compilation) are left as they are.
"""

from __future__ import annotations

import functools
import os
import sys
import tempfile

import warp as wp

NO_DRIVER_WARNING = "Could not find or load the NVIDIA CUDA driver"


@functools.cache
def init() -> None:
  """Initialises Warp (once per process); see the module's docstring for what it keeps quiet."""
  level = wp.config.log_level
  wp.config.log_level = max(level, wp.LOG_WARNING)  # the greeting is logged at INFO
  sys.stdout.flush()
  sys.stderr.flush()
  with tempfile.TemporaryFile() as captured:
    saved = os.dup(2)
    os.dup2(captured.fileno(), 2)
    try:
      wp.init()
    finally:
      sys.stderr.flush()
      os.dup2(saved, 2)
      os.close(saved)
      wp.config.log_level = level
    captured.seek(0)
    written = captured.read().decode(errors="replace")
  for line in written.splitlines():
    if NO_DRIVER_WARNING not in line:
      print(line, file=sys.stderr)


def cuda_device_count() -> int:
  """CUDA devices visible to this process [-] (0 without a driver)."""
  init()
  return int(wp.get_cuda_device_count())
