"""Compile per-interval CasADi functions to a shared library once, cached on disk by content hash.

The per-interval derivative functions are evaluated about 50 x (number of intervals) times per
candidate; compiled with gcc -O1 they run several times faster than CasADi's SX virtual machine
(-O2 was measured to take 16x longer to compile for no gain). The cache key is a hash of the
generated C, so a changed formulation or robot gets its own library, and concurrent workers
wait on a file lock instead of compiling the same file twice. Without a C compiler the functions
stay interpreted.
"""
from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import subprocess
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import casadi as ca

COMPILE_FLAGS = ("-O1", "-fPIC", "-shared", "-fno-math-errno")


def cache_dir() -> Path:
    root = os.environ.get("TOCSD_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "tocsd_ros")
    path = Path(root) / "codegen"
    path.mkdir(parents=True, exist_ok=True)
    return path


def compiler_available() -> bool:
    return shutil.which(os.environ.get("CC", "gcc")) is not None


def compile_functions(functions: dict[str, ca.Function]) -> dict[str, ca.Function]:
    """The same functions, loaded from compiled libraries (built on first use on this machine).

    Each function gets its own library, and the missing ones compile in parallel (one gcc per core):
    the Hessian alone is about half of the generated code."""
    if not compiler_available():
        return functions
    libraries = {key: _library_for(fn) for key, fn in functions.items()}
    missing = [(source, library) for source, library in libraries.values() if not library.exists()]
    if missing:
        with ThreadPoolExecutor(max_workers=max(1, min(len(missing), os.cpu_count() or 1))) as pool:
            list(pool.map(lambda job: _compile_once(*job), missing))
    return {key: ca.external(fn.name(), str(libraries[key][1])) for key, fn in functions.items()}


def _library_for(fn: ca.Function) -> tuple[bytes, Path]:
    """Generated C of one function and the cache path of its library (keyed by the source's hash)."""
    with tempfile.TemporaryDirectory() as tmp:
        generator = ca.CodeGenerator("tocsd_interval.c", {"with_header": False})
        generator.add(fn)
        generator.generate(tmp + os.sep)
        source = Path(tmp, "tocsd_interval.c").read_bytes()
    digest = hashlib.sha256(source + " ".join(COMPILE_FLAGS).encode()).hexdigest()[:20]
    return source, cache_dir() / f"tocsd_{digest}.so"


def _compile_once(source: bytes, library: Path) -> None:
    with open(library.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another worker may be compiling the same source
        if not library.exists():
            _compile(source, library)


def _compile(source: bytes, library: Path) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        c_file = Path(tmp, "tocsd_interval.c")
        c_file.write_bytes(source)
        partial = Path(tmp, library.name)
        subprocess.run([os.environ.get("CC", "gcc"), *COMPILE_FLAGS, str(c_file), "-o", str(partial), "-lm"],
                       check=True, capture_output=True)
        shutil.move(str(partial), library.with_suffix(".so.tmp"))
        os.replace(library.with_suffix(".so.tmp"), library)  # atomic: readers never see a half-written file
