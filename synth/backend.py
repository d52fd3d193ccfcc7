"""Start Mitsuba 3 with a working Dr.Jit backend.

Dr.Jit's LLVM backend needs libLLVM 16 or newer (LLVM 15 aborts with
"Cannot select ... fmaximum" when the ``sunsky`` emitter is loaded). When
``DRJIT_LIBLLVM_PATH`` is unset we look for a recent libLLVM ourselves, try it
in a subprocess (a bad one aborts the process, not an exception), and set the
variable before Dr.Jit is imported. With none that works we stop with a message
naming the package to install.

Variant: ``cuda_ad_rgb`` when a CUDA GPU is present (or ``ALLSKY_VARIANT``
asks for it), else ``llvm_ad_rgb``.
"""

from __future__ import annotations

import functools
import glob
import os
import re
import shutil
import subprocess
import sys

from allsky_core.errors import AllskyError


class BackendError(AllskyError, RuntimeError):
    """No usable Dr.Jit backend on this machine."""


_LIB_DIRS = (
    "/usr/lib/x86_64-linux-gnu",
    "/usr/lib/aarch64-linux-gnu",
    "/usr/lib64",
    "/usr/lib",
    "/usr/local/lib",
)
_MIN_LLVM = 16

_PROBE = (
    "import mitsuba as mi; mi.set_variant('llvm_ad_rgb'); "
    "s = mi.load_dict({'type': 'scene', 'e': {'type': 'sunsky'}}); print('ok')"
)


def _llvm_candidates() -> list[str]:
    """Paths of libLLVM shared objects, newest major version first."""
    found = {}
    for d in _LIB_DIRS:
        for path in glob.glob(os.path.join(d, "libLLVM*.so*")) + glob.glob(
            os.path.join(d, "llvm-*", "lib", "libLLVM*.so*")
        ):
            m = re.search(r"libLLVM[-.]?(\d+)", os.path.basename(path)) or re.search(
                r"llvm-(\d+)", path
            )
            if m and int(m.group(1)) >= _MIN_LLVM:
                found.setdefault(int(m.group(1)), path)
    return [found[k] for k in sorted(found, reverse=True)]


def _probe(path: str) -> bool:
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=path)
    try:
        out = subprocess.run(
            [sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=120
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return out.returncode == 0 and "ok" in out.stdout


def has_cuda() -> bool:
    """True when an NVIDIA GPU and driver are present."""
    return shutil.which("nvidia-smi") is not None and (
        subprocess.run(["nvidia-smi", "-L"], capture_output=True).returncode == 0
    )


def find_libllvm() -> str:
    """Path of a libLLVM that Dr.Jit can use; sets ``DRJIT_LIBLLVM_PATH``.

    Raises
    ------
    BackendError
        When no libLLVM >= 16 works; the message says what to install.
    """
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        if not os.path.exists(env):
            raise BackendError(f"DRJIT_LIBLLVM_PATH={env} does not exist")
        return env
    for path in _llvm_candidates():
        if _probe(path):
            os.environ["DRJIT_LIBLLVM_PATH"] = path
            return path
    raise BackendError(
        "no working libLLVM >= 16 found for Dr.Jit's LLVM backend "
        f"(looked in {', '.join(_LIB_DIRS)}). Install it with: "
        "apt-get install -y libllvm19   (or set DRJIT_LIBLLVM_PATH to a libLLVM-16+ .so)"
    )


def choose_variant() -> str:
    """The Mitsuba variant to use on this machine."""
    v = os.environ.get("ALLSKY_VARIANT")
    if v:
        return v
    return "cuda_ad_rgb" if has_cuda() else "llvm_ad_rgb"


@functools.lru_cache(maxsize=None)
def init_mitsuba(variant: str | None = None):
    """Import Mitsuba, set the variant and register our plugins; returns the module.

    Safe to call many times. Always call this instead of ``import mitsuba``.
    """
    variant = variant or choose_variant()
    if variant.startswith("llvm"):
        find_libllvm()
    import mitsuba as mi  # noqa: PLC0415 (import after the environment is set)

    try:
        mi.set_variant(variant)
    except Exception as exc:  # Mitsuba raises bare exceptions here
        raise BackendError(f"Mitsuba variant {variant!r} is not available: {exc}") from exc
    for register in _PLUGINS:
        register()
    return mi


#: Functions that register a plugin of ours for the active variant (:func:`add_plugin`).
_PLUGINS: list = []


def add_plugin(register) -> None:
    """Have :func:`init_mitsuba` call ``register()`` once the variant is set.

    A plugin module calls this when it is imported (:mod:`synth.sensor` does), so
    this module imports none of them; when Mitsuba is already started, ``register``
    runs at once. ``register`` must be safe to call again for the same variant.
    """
    if register not in _PLUGINS:
        _PLUGINS.append(register)
    if init_mitsuba.cache_info().currsize:
        register()
