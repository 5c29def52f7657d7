"""The numeric environment a case ran in: what can move its metrics in the last bits.

numpy and scipy versions, the BLAS libraries loaded in the process (OpenBLAS: version, the
CPU kernel it picked and its thread count, asked of the library itself), the thread
variables (OMP_NUM_THREADS, OPENBLAS_NUM_THREADS, MKL_NUM_THREADS) and the CPU model. A
multi-threaded BLAS splits products by thread count, and OpenBLAS picks its kernels by CPU,
so two workers that differ in any of these can give metrics that differ in the last bits
(`loco_launch.runtime` sets one BLAS thread for that reason).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import json
import os
import platform
import re
from pathlib import Path
from typing import Any, Mapping

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
_BLAS_LIBRARY = re.compile(r"^lib(scipy_)?openblas|^libmkl_rt|^libblis|^libblas\.so")


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo on Linux, else what platform says)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _loaded_blas() -> list[str]:
    """Paths of the BLAS shared libraries mapped into this process (Linux: /proc/self/maps)."""
    try:
        lines = Path("/proc/self/maps").read_text().splitlines()
    except OSError:
        return []
    paths = {line.rsplit(None, 1)[-1] for line in lines if "blas" in line or "mkl" in line or "blis" in line}
    return sorted(p for p in paths if p.startswith("/") and _BLAS_LIBRARY.match(os.path.basename(p)))


def _call(
    library: ctypes.CDLL, names: list[str], restype: type[ctypes.c_int] | type[ctypes.c_char_p] = ctypes.c_int
) -> Any:
    """The first of `names` the library has, called with no arguments (an int, bytes, None: ctypes' conversion
    of `restype`); None if it has none."""
    for name in names:
        function = getattr(library, name, None)
        if function is not None:
            function.restype = restype
            function.argtypes = []
            return function()
    return None


def _openblas_names(stem: str) -> list[str]:
    return [f"{prefix}openblas_{stem}{suffix}" for prefix in ("", "scipy_") for suffix in ("", "64_")]


def blas_library(path: str) -> dict[str, Any]:
    """One loaded BLAS library as it reports itself: name, version, CPU kernel, threads."""
    name = os.path.basename(path)
    package = os.path.basename(os.path.dirname(path))  # e.g. numpy.libs, scipy.libs, slycot.libs
    entry: dict[str, Any] = {"library": f"{package}/{re.sub(r'-[0-9a-f]{8}(?=[.]so)', '', name)}"}
    try:
        library = ctypes.CDLL(path)
    except OSError:
        return entry
    if "openblas" in name:
        config = _call(library, _openblas_names("get_config"), ctypes.c_char_p)
        core = _call(library, _openblas_names("get_corename"), ctypes.c_char_p)
        version = re.match(r"OpenBLAS (\S+)", config.decode()) if config else None
        entry.update(
            name="OpenBLAS",
            version=version.group(1) if version else None,
            core=core.decode() if core else None,
            threads=_call(library, _openblas_names("get_num_threads")),
        )
    elif "mkl" in name:
        entry.update(name="MKL", threads=_call(library, ["MKL_Get_Max_Threads"]))
    elif "blis" in name:
        entry.update(name="BLIS", threads=_call(library, ["bli_thread_get_num_threads"]))
    return entry


def _numpy_blas() -> dict[str, Any]:
    """numpy's build-time BLAS (numpy.show_config)."""
    import numpy as np

    try:
        blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
    except Exception:  # an old numpy, or one built without the config
        return {}
    return {"name": blas.get("name"), "version": blas.get("version")}


@functools.lru_cache(maxsize=8)
def _environment(libraries: tuple[str, ...]) -> str:
    import numpy as np
    import scipy

    env = {
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "numpy_blas": _numpy_blas(),
        "blas": [blas_library(p) for p in libraries],
        "thread_variables": {name: os.environ.get(name) for name in THREAD_VARIABLES},
        "cpu": cpu_model(),
        "machine": platform.machine(),
        "python": platform.python_version(),
    }
    return json.dumps(env, sort_keys=True)


def numeric_environment() -> dict[str, Any]:
    """This process's numeric environment, with the BLAS libraries loaded so far (ask it after the work:
    a library loaded later, e.g. slycot's, is not in it). Asked once per set of libraries."""
    import scipy.linalg  # noqa: F401  (loads scipy's BLAS, which the integrator's expm uses)

    environment: dict[str, Any] = json.loads(_environment(tuple(_loaded_blas())))
    return environment


def fingerprint(env: Mapping[str, Any] | None) -> str | None:
    """A short digest of a numeric environment (equal environments, equal digests); None for none."""
    if not env:
        return None
    return hashlib.sha256(json.dumps(env, sort_keys=True).encode()).hexdigest()[:12]


def _flat(env: Mapping[str, Any]) -> dict[str, Any]:
    flat: dict[str, Any] = {
        "numpy": env.get("numpy"),
        "scipy": env.get("scipy"),
        "cpu": env.get("cpu"),
        "python": env.get("python"),
        "machine": env.get("machine"),
    }
    for key, value in (env.get("numpy_blas") or {}).items():
        flat[f"numpy BLAS {key}"] = value
    for entry in env.get("blas") or []:
        for key, value in entry.items():
            if key != "library":
                flat[f"{entry.get('library')} {key}"] = value
    for key, value in (env.get("thread_variables") or {}).items():
        flat[key] = value
    return flat


def describe(env: Mapping[str, Any] | None) -> str:
    """One line: numpy, the BLAS libraries (version, kernel, threads), the thread variables, the CPU."""
    if not env:
        return "not recorded"
    blas = "; ".join(
        f"{b.get('name', b.get('library'))} {b.get('version') or '?'} ({b.get('library')}, "
        f"core {b.get('core') or '?'}, {b.get('threads') if b.get('threads') is not None else '?'} "
        f"thread(s))"
        for b in env.get("blas") or []
    )
    variables = ", ".join(f"{k}={'unset' if v is None else v}" for k, v in (env.get("thread_variables") or {}).items())
    return (
        f"numpy {env.get('numpy')}, scipy {env.get('scipy')}; {blas or 'no BLAS found'}; {variables}; "
        f"CPU {env.get('cpu')}"
    )


def difference(a: Mapping[str, Any] | None, b: Mapping[str, Any] | None) -> str:
    """What differs between two environments, e.g. "OPENBLAS_NUM_THREADS unset vs 1" ("" if nothing)."""
    if not a or not b:
        return "" if a == b else "one environment not recorded"
    fa, fb = _flat(a), _flat(b)
    parts = [
        f"{key} {'unset' if fa.get(key) is None else fa.get(key)} vs {'unset' if fb.get(key) is None else fb.get(key)}"
        for key in sorted(set(fa) | set(fb))
        if fa.get(key) != fb.get(key)
    ]
    return "; ".join(parts)
