"""Point the ros-* wheels' exported CMake files at this venv's Python.

The Jazzy wheels were built in a manylinux container; their
``share/*/cmake/*Export.cmake`` files name that container's Python include
directory and numpy include directory. CMake's generate step fails on paths
that do not exist, so replace them with this interpreter's. Idempotent: a
second run finds nothing to replace. Run with the venv's python.
"""

from __future__ import annotations

import sys
import sysconfig
from pathlib import Path

import numpy

BUILD_PYTHON_INCLUDE = "/opt/python/cp311-cp311/include/python3.11"
BUILD_NUMPY_INCLUDE = "/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include"


def main() -> int:
    prefix = Path(sys.prefix)
    replacements = {BUILD_PYTHON_INCLUDE: sysconfig.get_paths()["include"], BUILD_NUMPY_INCLUDE: numpy.get_include()}
    for target in replacements.values():
        if not Path(target).is_dir():
            print(f"patch_cmake_exports: missing include dir {target}", file=sys.stderr)
            return 1
    patched = 0
    for path in sorted(prefix.glob("share/*/cmake/*Export.cmake")):
        text = path.read_text()
        new = text
        for old, repl in replacements.items():
            new = new.replace(old, repl)
        if new != text:
            path.write_text(new)
            patched += 1
    print(f"patched {patched} exported CMake file(s) under {prefix}/share")
    return 0


if __name__ == "__main__":
    sys.exit(main())
