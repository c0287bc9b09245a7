"""Build and load the crutchgait MuJoCo engine plugins (C sources in this folder).

The plugin library is compiled on first use against the *installed* mujoco wheel
(its ``include/`` headers and its ``libmujoco.so.<version>``), into a cache folder
keyed by the mujoco version and a hash of the C sources, so an upgrade of either
triggers a rebuild and a stale library is never loaded.  One ``cc`` call, ~0.5 s.

Environment variables:

``CRUTCHGAIT_CACHE``
    cache folder (default ``$XDG_CACHE_HOME/crutchgait`` or ``~/.cache/crutchgait``).
``CC``
    the C compiler (default: ``cc``, then ``gcc``, then ``clang``).

Registered plugins: ``crutchgait.muscle`` and ``crutchgait.shoulder`` (actuators),
``crutchgait.contact`` and ``crutchgait.joint_passive`` (passive forces), and
``crutchgait.bdf2`` (the second-order step, :mod:`crutchenv.bdf2`; its instance is
added only by ``load_model(..., second_order=True)``).

Importing this module (or ``crutchenv``) builds and loads nothing: the first
``crutchenv.load_model``/``load_spec`` calls :func:`load`.  :func:`is_loaded`
says whether this process has loaded the library, :func:`load_error` tries and
returns the error text instead of raising (for ``crutchgait doctor``).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
from pathlib import Path

import mujoco

from ..atomic import replacing

SOURCE_DIR = Path(__file__).resolve().parent
SOURCES = ("common.h", "muscle.c", "shoulder.c", "contact.c", "joint_passive.c", "bdf2.c",
           "register.c")
PLUGIN_NAMES = (
    "crutchgait.muscle",
    "crutchgait.shoulder",
    "crutchgait.contact",
    "crutchgait.joint_passive",
    "crutchgait.bdf2",
)
SUPPORTED_MUJOCO = ((4, 0), (4, 1))  # [lower, upper) on (major, minor)


class PluginError(RuntimeError):
    """The plugin library could not be built, loaded or registered."""


_loaded_path: Path | None = None


def check_mujoco_version(version: str | None = None) -> None:
    """Raise PluginError if the installed mujoco is outside the supported range."""
    version = version or mujoco.__version__
    major_minor = tuple(int(p) for p in version.split(".")[:2])
    lo, hi = SUPPORTED_MUJOCO
    if not lo <= major_minor < hi:
        raise PluginError(
            f"crutchgait needs mujoco >={lo[0]}.{lo[1]},<{hi[0]}.{hi[1]}, found {version}. "
            f"Install the supported version in a fresh virtual environment: "
            f"pip install 'mujoco>={lo[0]}.{lo[1]},<{hi[0]}.{hi[1]}' (do not upgrade an "
            f"existing mujoco venv in place)."
        )


def mujoco_dir() -> Path:
    """The folder of the installed mujoco package (headers and libmujoco)."""
    return Path(mujoco.__file__).resolve().parent


def mujoco_library() -> Path:
    """Path of the installed wheel's ``libmujoco.so.<version>``."""
    lib = mujoco_dir() / f"libmujoco.so.{mujoco.__version__}"
    if lib.exists():
        return lib
    candidates = sorted(mujoco_dir().glob("libmujoco.so*"))
    if not candidates:
        raise PluginError(
            f"no libmujoco.so* in {mujoco_dir()}: the mujoco installation is incomplete. "
            "Reinstall it: pip install --force-reinstall 'mujoco>=4.0.1,<4.1'"
        )
    return candidates[-1]


def find_compiler() -> str:
    """The C compiler to use: $CC, else cc, gcc or clang on PATH."""
    for name in filter(None, (os.environ.get("CC"), "cc", "gcc", "clang")):
        path = shutil.which(name)
        if path:
            return path
    raise PluginError(
        "no C compiler found (looked for $CC, cc, gcc, clang): crutchgait compiles its MuJoCo "
        "plugins on first use. Install one, e.g. `apt-get install gcc` (Debian/Ubuntu) or "
        "`dnf install gcc`, or set CC to a compiler."
    )


def source_hash() -> str:
    """Hash of the C sources (part of the cache key)."""
    h = hashlib.sha256()
    for name in SOURCES:
        h.update(name.encode())
        h.update((SOURCE_DIR / name).read_bytes())
    return h.hexdigest()[:16]


def cache_dir() -> Path:
    """The cache root for compiled plugin libraries."""
    root = os.environ.get("CRUTCHGAIT_CACHE")
    if root:
        return Path(root)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "crutchgait"


def library_path() -> Path:
    """Where the plugin library for this mujoco version and these sources lives."""
    key = f"mujoco-{mujoco.__version__}-{source_hash()}"
    return cache_dir() / "plugins" / key / "libcrutchgait_plugins.so"


def build(force: bool = False, verbose: bool = False) -> Path:
    """Compile the plugin library if it is not in the cache; return its path.

    The library is written to a temporary file and renamed into place, so
    concurrent builds (parallel test workers, sweep processes) never see a
    half-written file.
    """
    check_mujoco_version()
    target = library_path()
    if target.exists() and not force:
        return target
    compiler = find_compiler()
    include = mujoco_dir() / "include"
    if not (include / "mujoco" / "mjplugin.h").exists():
        raise PluginError(
            f"the mujoco wheel has no headers in {include}: reinstall mujoco "
            "(pip install --force-reinstall 'mujoco>=4.0.1,<4.1')"
        )
    libmujoco = mujoco_library()
    with replacing(target) as tmp:
        _compile(compiler, include, libmujoco, tmp, verbose)
    return target


def _compile(compiler: str, include: Path, libmujoco: Path, out: Path, verbose: bool) -> None:
    """One compiler call building the plugin library into `out`."""
    cmd = [
        compiler, "-shared", "-fPIC", "-O2", "-std=c11", "-Wall",
        f"-I{include}",
        *[str(SOURCE_DIR / s) for s in SOURCES if s.endswith(".c")],
        f"-L{libmujoco.parent}", f"-l:{libmujoco.name}", f"-Wl,-rpath,{libmujoco.parent}",
        "-lm", "-ldl", "-o", str(out),
    ]
    if verbose:
        print(" ".join(cmd))
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        raise PluginError(
            f"compiling the crutchgait plugins failed ({compiler}, exit "
            f"{result.returncode}):\n{result.stderr.strip()}\n"
            "Check that the compiler works and that the mujoco wheel is complete."
        )


def registered_plugins() -> list[str]:
    """Names of the crutchgait plugins that MuJoCo currently knows."""
    found = []
    for name in PLUGIN_NAMES:
        xml = f'<mujoco><extension><plugin plugin="{name}"/></extension></mujoco>'
        try:
            mujoco.MjSpec.from_string(xml).compile()
            found.append(name)
        except ValueError:
            pass
    return found


def load(path: str | os.PathLike | None = None) -> Path:
    """Build (if needed) and load the plugin library into this process.

    Must run before any model that uses the plugins is compiled;
    ``crutchenv.load_model`` and ``load_spec`` call it.  Loading twice is harmless.  Raises PluginError if the
    library cannot be built or loaded, or registers none of the plugins.
    """
    global _loaded_path
    if _loaded_path is not None and path is None:
        return _loaded_path
    lib = Path(path) if path is not None else build()
    if not lib.exists():
        raise PluginError(f"plugin library {lib} does not exist")
    try:
        mujoco.mj_loadPluginLibrary(str(lib.resolve()))
    except mujoco.FatalError as exc:
        raise PluginError(
            f"MuJoCo could not load the plugin library {lib}: {exc}. Delete the cache "
            f"({cache_dir()}) to force a rebuild against the installed mujoco."
        ) from exc
    missing = sorted(set(PLUGIN_NAMES) - set(registered_plugins()))
    if missing:
        raise PluginError(
            f"the library {lib} loaded but did not register {', '.join(missing)}. "
            f"Delete {cache_dir()} and retry; if it persists the sources are broken."
        )
    _loaded_path = lib
    return lib


def is_loaded() -> bool:
    """Whether this process has loaded the plugin library (by :func:`load`)."""
    return _loaded_path is not None


def loaded_path() -> Path | None:
    """The plugin library this process loaded, None before :func:`load`."""
    return _loaded_path


def load_error() -> str | None:
    """Build and load the library if needed; None if that works, else the
    PluginError's message (with its fix).  Never raises PluginError."""
    try:
        load()
    except PluginError as exc:
        return str(exc)
    return None
