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
    """The same functions, loaded from a compiled library (built on first use on this machine)."""
    if not compiler_available():
        return functions
    with tempfile.TemporaryDirectory() as tmp:
        generator = ca.CodeGenerator("tocsd_interval.c", {"with_header": False})
        for fn in functions.values():
            generator.add(fn)
        generator.generate(tmp + os.sep)
        source = Path(tmp, "tocsd_interval.c").read_bytes()
    digest = hashlib.sha256(source + " ".join(COMPILE_FLAGS).encode()).hexdigest()[:20]
    library = cache_dir() / f"tocsd_{digest}.so"
    if not library.exists():
        with open(cache_dir() / f"tocsd_{digest}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # another worker may be compiling the same source
            if not library.exists():
                _compile(source, library)
    return {key: ca.external(fn.name(), str(library)) for key, fn in functions.items()}


def _compile(source: bytes, library: Path) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        c_file = Path(tmp, "tocsd_interval.c")
        c_file.write_bytes(source)
        partial = Path(tmp, library.name)
        subprocess.run([os.environ.get("CC", "gcc"), *COMPILE_FLAGS, str(c_file), "-o", str(partial), "-lm"],
                       check=True, capture_output=True)
        shutil.move(str(partial), library.with_suffix(".so.tmp"))
        os.replace(library.with_suffix(".so.tmp"), library)  # atomic: readers never see a half-written file
