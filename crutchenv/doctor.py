"""Environment checks behind ``crutchgait doctor``: can this machine do the job?

Each check returns a :class:`Check` (name, status ok/warn/fail, detail, fix,
whether it is essential).  :func:`run_checks` runs them all (the rendering
probes in subprocesses, in parallel, since ``MUJOCO_GL`` is read at import);
:func:`format_table` prints them; :func:`essential_ok` is the verdict.

Checks: Python, the C compiler, mujoco's version, the plugin library (build,
load, registration, model compile), rendering with the current ``MUJOCO_GL``
and with each of egl/osmesa, ffmpeg (imageio-ffmpeg version and a tiny h264
encode), IPOPT (CasADi ``nlpsol`` on a one-variable problem, MUMPS; HSL solvers
are never requested: probing them can crash the process), Gymnasium and
matplotlib.
"""

from __future__ import annotations

import importlib.metadata as metadata
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

OK, WARN, FAIL = "ok", "warn", "fail"


@dataclass
class Check:
    """One line of the doctor's report."""

    name: str
    status: str          # "ok", "warn" or "fail"
    detail: str
    fix: str = ""
    essential: bool = True
    seconds: float = 0.0

    def as_dict(self) -> dict:
        return asdict(self)


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _first_line(cmd: list[str]) -> str:
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"({exc})"
    text = (res.stdout or res.stderr).strip().splitlines()
    return text[0] if text else ""


# ---------------------------------------------------------------- the checks

def check_python() -> Check:
    v = sys.version_info
    ok = v >= (3, 11)
    return Check("python", OK if ok else FAIL, f"{sys.version.split()[0]} ({sys.executable})",
                 "" if ok else "crutchgait needs Python >= 3.11: make a venv with a newer one")


def check_compiler() -> Check:
    from crutchenv import plugins
    try:
        cc = plugins.find_compiler()
    except plugins.PluginError as exc:
        return Check("C compiler", FAIL, "none found", str(exc))
    return Check("C compiler", OK, f"{cc}: {_first_line([cc, '--version'])}")


def check_mujoco() -> Check:
    from crutchenv import plugins
    import mujoco
    try:
        plugins.check_mujoco_version()
    except plugins.PluginError as exc:
        return Check("mujoco", FAIL, mujoco.__version__, str(exc))
    return Check("mujoco", OK, f"{mujoco.__version__} ({plugins.mujoco_dir()})")


def check_plugins() -> Check:
    from crutchenv import plugins
    import crutchenv
    try:
        lib = plugins.build()
        plugins.load()
        found = plugins.registered_plugins()
        model = crutchenv.load_model()
    except Exception as exc:  # PluginError, ValueError from the compiler
        return Check("plugins", FAIL, f"{type(exc).__name__}: {exc}",
                     f"delete the cache {plugins.cache_dir()} and rerun; check the compiler")
    missing = sorted(set(plugins.PLUGIN_NAMES) - set(found))
    if missing:
        return Check("plugins", FAIL, f"not registered: {', '.join(missing)}",
                     f"delete {plugins.cache_dir()} and rerun")
    return Check("plugins", OK, f"{len(found)} registered, model compiles "
                 f"(nq={model.nq}, nu={model.nu}); {lib}")


def check_rendering(probe_timeout: float = 60.0) -> list[Check]:
    """The current MUJOCO_GL (essential) and each backend (informative)."""
    from crutchenv import render
    import crutchenv
    current = render.current_backend()
    names = list(dict.fromkeys([current, *render.BACKENDS]))
    with ThreadPoolExecutor(len(names)) as pool:
        results = dict(zip(names, pool.map(
            lambda n: render.probe_backend(n, probe_timeout), names)))
    working = [n for n in render.BACKENDS if results[n][0]]
    out = []
    ok, msg = results[current]
    label = f"rendering (MUJOCO_GL={current or 'unset'})"
    if ok:
        out.append(Check(label, OK, msg))
    else:
        import_error = getattr(crutchenv, "GL_IMPORT_ERROR", None)
        detail = msg + (f" [import mujoco: {import_error}]" if import_error else "")
        if working:
            fix = (f"set MUJOCO_GL={working[0]} (it works here), e.g. "
                   f"`export MUJOCO_GL={working[0]}`")
        else:
            fix = (f"install `{render.DEBIAN_PACKAGES['egl']}` and use MUJOCO_GL=egl, or "
                   f"`{render.DEBIAN_PACKAGES['osmesa']}` and MUJOCO_GL=osmesa")
        out.append(Check(label, FAIL, detail, fix))
    for name in render.BACKENDS:
        if name == current:
            continue
        ok, msg = results[name]
        out.append(Check(f"backend {name}", OK if ok else WARN, msg,
                         "" if ok else f"only needed as a fallback: "
                         f"`sudo apt-get install {render.DEBIAN_PACKAGES[name]}`",
                         essential=False))
    return out


def check_ffmpeg() -> Check:
    from crutchenv import render
    import numpy as np
    version = _version("imageio-ffmpeg")
    mediapy = _version("mediapy")
    try:
        exe = render.find_ffmpeg()
    except render.RenderError as exc:
        return Check("ffmpeg", FAIL, f"imageio-ffmpeg {version or 'not installed'}", str(exc))
    line = " ".join(_first_line([exe, "-version"]).split()[:3])
    detail = (f"imageio-ffmpeg {version or 'not installed'}, mediapy {mediapy}; {line}")
    try:
        with tempfile.TemporaryDirectory() as tmp:
            frames = np.zeros((4, 16, 16, 3), np.uint8)
            frames[:, 4:12, 4:12] = 200
            render.write_video(Path(tmp) / "probe.mp4", frames, 10)
    except Exception as exc:
        return Check("ffmpeg", FAIL, f"{detail}; h264 encode failed: {exc}",
                     f"pip install '{render.IMAGEIO_FFMPEG_SPEC}' (bundles an ffmpeg with "
                     "libx264)")
    if version and tuple(int(p) for p in version.split(".")[:2]) >= (0, 8):
        return Check("ffmpeg", WARN, f"{detail}; h264 encode works",
                     "imageio-ffmpeg >= 0.8 bundles ffmpeg 9, which breaks "
                     f"mediapy.read_video (tests): pip install '{render.IMAGEIO_FFMPEG_SPEC}'")
    return Check("ffmpeg", OK, f"{detail}; h264 encode works")


def check_ipopt() -> Check:
    import numpy as np
    try:
        import casadi as ca
    except ImportError as exc:
        return Check("IPOPT (casadi)", FAIL, f"casadi not importable: {exc}",
                     "pip install 'casadi>=3.6,<4'")
    try:
        x = ca.SX.sym("x", 2)
        nlp = {"x": x, "f": (x[0] - 1) ** 2 + (x[1] - 2) ** 2, "g": x[0] + x[1]}
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                "ipopt.linear_solver": "mumps"}
        solver = ca.nlpsol("doctor", "ipopt", nlp, opts)
        res = solver(x0=[0, 0], lbg=-10, ubg=2)
        stats = solver.stats()
    except Exception as exc:
        return Check("IPOPT (casadi)", FAIL, f"casadi {ca.__version__}: {exc}",
                     "reinstall casadi (its wheel bundles IPOPT with MUMPS): "
                     "pip install --force-reinstall 'casadi>=3.6,<4'")
    xs = np.asarray(res["x"]).ravel()
    good = stats.get("success") and abs(xs[0] - 0.5) < 1e-5 and abs(xs[1] - 1.5) < 1e-5
    detail = (f"casadi {ca.__version__}, ipopt+mumps: {stats.get('return_status')} in "
              f"{stats.get('iter_count')} iterations")
    if not good:
        return Check("IPOPT (casadi)", FAIL, f"{detail}, x = {xs.tolist()}",
                     "IPOPT gave a wrong answer on a tiny problem: reinstall casadi")
    return Check("IPOPT (casadi)", OK, detail)


def check_gymnasium() -> Check:
    try:
        import gymnasium
    except ImportError as exc:
        return Check("gymnasium", FAIL, f"not importable: {exc}",
                     "pip install 'gymnasium[mujoco]>=1.0,<2'")
    from crutchenv.registration import ENV_ID as env_id
    if env_id in gymnasium.registry:
        return Check("gymnasium", OK, f"{gymnasium.__version__}, {env_id} registered")
    return Check("gymnasium", WARN, f"{gymnasium.__version__}, {env_id} not registered "
                 "although crutchenv is imported",
                 "crutchenv.registration.register_envs() registers it by hand")


def check_matplotlib() -> Check:
    try:
        import io

        import matplotlib
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        fig = Figure(figsize=(1, 1))
        FigureCanvasAgg(fig)
        fig.subplots().plot([0, 1], [0, 1])
        fig.savefig(io.BytesIO(), format="png")
    except Exception as exc:
        return Check("matplotlib", FAIL, f"{type(exc).__name__}: {exc}",
                     "pip install 'matplotlib>=3.8'")
    return Check("matplotlib", OK, f"{matplotlib.__version__} (Agg, PNG ok)")


def _timed(fn, *args):
    t = time.perf_counter()
    try:
        res = fn(*args)
    except Exception as exc:  # a check must never take the doctor down
        name = fn.__name__.replace("check_", "")
        res = Check(name, FAIL, f"the check itself crashed: {type(exc).__name__}: {exc}")
    dt = time.perf_counter() - t
    for c in res if isinstance(res, list) else [res]:
        c.seconds = round(dt, 2)
    return res


def run_checks(probe_timeout: float = 60.0) -> list[Check]:
    """Run every check; never raises.  The rendering probes run in parallel."""
    with ThreadPoolExecutor(2) as pool:
        rendering = pool.submit(_timed, check_rendering, probe_timeout)
        checks = [_timed(fn) for fn in (check_python, check_compiler, check_mujoco,
                                        check_plugins)]
        rest = [_timed(fn) for fn in (check_ffmpeg, check_ipopt, check_gymnasium,
                                      check_matplotlib)]
        checks += rendering.result() + rest
    return checks


def essential_ok(checks: list[Check]) -> bool:
    """True if no essential check failed (warnings are fine)."""
    return not any(c.essential and c.status == FAIL for c in checks)


def format_table(checks: list[Check], width: int | None = None) -> str:
    """A plain-text table: check | status | detail (and fix)."""
    width = width or max(80, shutil.get_terminal_size((100, 24)).columns)
    name_w = max(len("check"), *(len(c.name) for c in checks))
    status_w = 6
    text_w = max(30, width - name_w - status_w - 4)
    lines = [f"{'check':<{name_w}}  {'status':<{status_w}}  detail / fix",
             f"{'-' * name_w}  {'-' * status_w}  {'-' * min(text_w, 40)}"]
    for c in checks:
        status = c.status.upper() if c.status != OK else OK
        body = c.detail + (f"\nfix: {c.fix}" if c.fix else "")
        wrapped = []
        for para in body.splitlines():
            wrapped += textwrap.wrap(para, text_w, break_on_hyphens=False,
                                   break_long_words=False) or [""]
        pad = " " * (name_w + status_w + 4)
        lines.append(f"{c.name:<{name_w}}  {status:<{status_w}}  {wrapped[0]}")
        lines += [pad + w for w in wrapped[1:]]
    verdict = ("all essential checks passed" if essential_ok(checks) else
               "essential checks FAILED: see the fixes above")
    lines.append("")
    lines.append(verdict)
    return "\n".join(lines)


def environment() -> dict:
    """The environment variables that matter for the checks."""
    return {k: os.environ.get(k) for k in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY",
                                           "WAYLAND_DISPLAY", "CC", "CRUTCHGAIT_CACHE",
                                           "IMAGEIO_FFMPEG_EXE")}
