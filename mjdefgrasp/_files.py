"""Writing a file so that readers, and a run resumed after a kill, never see it half written."""

from __future__ import annotations

import glob
import os
import pathlib

import numpy as np


def atomic_write(path: pathlib.Path, write) -> None:
  """Calls write(tmp) then renames tmp onto path, so readers never see a partial file.

  A writer killed before its rename leaves its temporary behind. Every output path is written
  again when a killed run resumes (its grasp, unit or table is redone), so the next writer of
  the path removes those orphans once its own file is in place. Each path has one writer at a
  time; a temporary whose writer is still a live process on this host is left alone all the same.
  """
  tmp = path.with_name(f"{_TEMPORARY_PREFIX}{path.name}.{os.getpid()}{_TEMPORARY_SUFFIX}")
  try:
    write(tmp)
    os.replace(tmp, path)
  finally:
    if tmp.exists():
      tmp.unlink()
  remove_orphaned_temporaries(path)


def atomic_save_npz(path: pathlib.Path, **arrays: np.ndarray) -> None:
  """np.savez through atomic_write."""

  def write(tmp: pathlib.Path) -> None:
    with open(tmp, "wb") as f:  # a file object, since np.savez appends .npz to other names
      np.savez(f, **arrays)

  atomic_write(path, write)


_TEMPORARY_PREFIX, _TEMPORARY_SUFFIX = ".", ".tmp"


def remove_orphaned_temporaries(path: pathlib.Path) -> list[pathlib.Path]:
  """Removes temporaries of path left by writers that are no longer running; returns them."""
  prefix = f"{_TEMPORARY_PREFIX}{path.name}."
  removed = []
  for tmp in path.parent.glob(f"{glob.escape(prefix)}*{_TEMPORARY_SUFFIX}"):
    pid = tmp.name[len(prefix) : -len(_TEMPORARY_SUFFIX)]
    if pid.isdigit() and not _process_is_running(int(pid)):
      tmp.unlink(missing_ok=True)
      removed.append(tmp)
  return removed


def _process_is_running(pid: int) -> bool:
  if pid == os.getpid():
    return True
  try:
    os.kill(pid, 0)  # signal 0 only asks whether the process exists
  except ProcessLookupError:
    return False
  except OSError:  # it exists but belongs to another user, or the platform cannot tell
    return True
  # A killed worker whose new parent never reaps it stays a zombie, which signal 0 still finds.
  try:
    stat = pathlib.Path(f"/proc/{pid}/stat").read_text()
  except OSError:
    return True
  return stat[stat.rindex(")") + 2 :].split(maxsplit=1)[0] not in ("Z", "X")
