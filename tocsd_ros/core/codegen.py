"""Compile per-interval CasADi functions to a shared library once, cached on disk by content hash;
record, per formulation, which libraries and sparsity patterns it uses, so a later process loads them
without differentiating anything.

The per-interval derivative functions are evaluated about 50 x (number of intervals) times per
candidate; compiled with gcc -O1 they run several times faster than CasADi's SX virtual machine
(-O2 was measured to take 16x longer to compile for no gain). The cache key is a hash of the
generated C, so a changed formulation or robot gets its own library, and concurrent workers
wait on a file lock instead of compiling the same file twice. Without a C compiler the functions
stay interpreted.

Generating that C needs the symbolic derivatives (Talos: about 30 s and 0.6 GB, then 9 s of code
generation), so ``cached_derivatives`` keys a small manifest by the *formulation* (the caller's hash of
everything the functions depend on) and, when it exists, loads the recorded libraries directly.
"""
from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable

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


def _compiled_libraries(functions: dict[str, ca.Function]) -> dict[str, Path]:
    """The library of each function, compiled on first use on this machine.

    Each function gets its own library, and the missing ones compile in parallel (one gcc per core)."""
    libraries = {key: _library_for(fn) for key, fn in functions.items()}
    # largest source first, so the longest compile never starts last and holds the build alone
    missing = sorted(((source, library) for source, library in libraries.values() if not library.exists()),
                     key=lambda job: len(job[0]), reverse=True)
    if missing:
        with ThreadPoolExecutor(max_workers=max(1, min(len(missing), os.cpu_count() or 1))) as pool:
            list(pool.map(lambda job: _compile_once(*job), missing))
    return {key: library for key, (_, library) in libraries.items()}


Derivatives = tuple[dict[str, ca.Function], dict[str, ca.Sparsity]]


def cached_derivatives(formulation: str, make: Callable[[], Derivatives]) -> Derivatives:
    """Compiled functions and sparsity patterns of a formulation: from this machine's cache when it was
    built before, else ``make()``-d, compiled and recorded. ``formulation`` must change whenever the
    functions would (the compile flags are added here)."""
    if not compiler_available():
        return make()
    manifest = _manifest(formulation)
    entry = _recorded(manifest)
    if entry is None:
        functions, patterns = make()
        libraries = _compiled_libraries(functions)
        entry = {"functions": {key: (fn.name(), libraries[key].name) for key, fn in functions.items()},
                 "patterns": {key: pattern.serialize() for key, pattern in patterns.items()}}
        partial = manifest.with_suffix(f".{os.getpid()}.tmp")
        partial.write_text(json.dumps(entry))
        os.replace(partial, manifest)  # atomic: a concurrent reader sees all of it or nothing
    functions = {key: ca.external(name, str(cache_dir() / library))
                 for key, (name, library) in entry["functions"].items()}
    return functions, {key: ca.Sparsity.deserialize(text) for key, text in entry["patterns"].items()}


def is_cached(formulation: str) -> bool:
    """Whether ``cached_derivatives`` would load this formulation without deriving or compiling it."""
    return not compiler_available() or _recorded(_manifest(formulation)) is not None


def _manifest(formulation: str) -> Path:
    return cache_dir() / f"formulation_{_digest(formulation.encode())}.json"


def _recorded(manifest: Path) -> dict | None:
    """The manifest's entry if it and every library it names exist."""
    if not manifest.exists():
        return None
    entry = json.loads(manifest.read_text())
    return entry if all((cache_dir() / library).exists() for _, library in entry["functions"].values()) else None


def _digest(data: bytes) -> str:
    return hashlib.sha256(data + " ".join(COMPILE_FLAGS).encode()).hexdigest()[:20]


def _library_for(fn: ca.Function) -> tuple[bytes, Path]:
    """Generated C of one function and the cache path of its library (keyed by the source's hash)."""
    with tempfile.TemporaryDirectory() as tmp:
        generator = ca.CodeGenerator("tocsd_interval.c", {"with_header": False})
        generator.add(fn)
        generator.generate(tmp + os.sep)
        source = Path(tmp, "tocsd_interval.c").read_bytes()
    return source, cache_dir() / f"tocsd_{_digest(source)}.so"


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
