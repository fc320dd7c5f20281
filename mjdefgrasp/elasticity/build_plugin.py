"""In-place development build of the plugin: `python -m mjdefgrasp.elasticity.build_plugin`.

`pip install .` builds it through scikit-build-core; this helper does the same CMake build into
build/plugin and copies the library next to the Python modules of a source checkout.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from mjdefgrasp.elasticity import _plugin


def main() -> int:
  package_dir = Path(__file__).resolve().parent
  build_dir = package_dir.parents[1] / "build" / "plugin"
  build_dir.mkdir(parents=True, exist_ok=True)
  subprocess.run(
      ["cmake", "-S", str(package_dir / "plugin"), "-B", str(build_dir),
       f"-DPython_EXECUTABLE={sys.executable}", "-DCMAKE_BUILD_TYPE=Release"],
      check=True,
  )
  subprocess.run(["cmake", "--build", str(build_dir), "-j2"], check=True)
  built = build_dir / _plugin.LIBRARY_NAME
  target = _plugin.library_path()
  # This process has the old library mapped (importing mjdefgrasp registers the plugin): writing
  # over it in place crashed the interpreter at exit, so the new one arrives under a new inode.
  staged = target.with_name(target.name + ".new")
  shutil.copy2(built, staged)
  os.replace(staged, target)
  print(f"installed {target}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
