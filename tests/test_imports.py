"""Light imports: ``import crutchenv``, ``import optimize``, ``Solution.load`` and
``crutchgait --help`` build and load no plugin library and import no gymnasium;
the first ``load_model`` loads the plugins, and ``CrutchGait-v0`` is registered
with Gymnasium whichever of the two packages a process imports first.

Each check runs in a fresh interpreter (``sys.modules`` of this one has
everything), and looks at what the process has mapped (``/proc/self/maps``) as
well as at ``crutchenv.plugins.is_loaded()``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from crutchenv.references import reference_path

_PRELUDE = """
import json, sys
def mapped_plugin_library():
    try:
        with open("/proc/self/maps") as f:
            return "libcrutchgait_plugins" in f.read()
    except OSError:
        return None
def report(**extra):
    import crutchenv
    print("REPORT " + json.dumps(dict(
        gymnasium="gymnasium" in sys.modules,
        gymnasium_mujoco="gymnasium.envs.mujoco" in sys.modules,
        env="crutchenv.env" in sys.modules,
        plugins_loaded=crutchenv.plugins.is_loaded(),
        plugin_library_mapped=mapped_plugin_library(), **extra)))
"""


def _run(code: str, timeout: float = 120) -> dict:
    """Run ``code`` (after the prelude) in a fresh interpreter; its REPORT line."""
    r = subprocess.run([sys.executable, "-c", _PRELUDE + textwrap.dedent(code)],
                       capture_output=True, text=True, timeout=timeout, env=os.environ.copy())
    assert r.returncode == 0, r.stderr[-3000:]
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("REPORT ")]
    assert lines, r.stdout[-3000:]
    return json.loads(lines[-1][len("REPORT "):])


def _assert_light(report: dict) -> None:
    assert not report["gymnasium"], report
    assert not report["env"], report
    assert not report["plugins_loaded"], report
    assert report["plugin_library_mapped"] in (False, None), report


def test_import_crutchenv_optimize_and_load_a_solution_stay_light():
    path = reference_path("low")
    report = _run(f"""
        import crutchenv, optimize
        from crutchenv.solution import Solution
        sol = Solution.load({str(path)!r})
        report(nodes=len(sol.t))
        """)
    _assert_light(report)
    assert report["nodes"] > 1


def test_cli_help_stays_light():
    report = _run("""
        from crutchenv import cli
        try:
            cli.main(["--help"])
        except SystemExit as exc:
            assert exc.code in (0, None), exc.code
        report()
        """)
    _assert_light(report)


def test_mujoco_gl_defaults_to_egl_before_mujoco_is_imported():
    env = {k: v for k, v in os.environ.items()
           if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")}
    r = subprocess.run([sys.executable, "-c",
                        "import sys, os, crutchenv; print(os.environ.get('MUJOCO_GL'))"],
                       capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.strip().splitlines()[-1] == "egl"


def test_first_load_model_loads_the_plugins():
    report = _run("""
        import crutchenv
        assert not crutchenv.plugins.is_loaded()
        m = crutchenv.load_model()
        report(nu=m.nu, error=crutchenv.plugin_error(),
               path=str(crutchenv.plugins.loaded_path()))
        """)
    assert report["plugins_loaded"] and report["plugin_library_mapped"] in (True, None)
    assert report["error"] is None and report["nu"] >= 6
    assert not report["gymnasium"], report   # a model needs no gymnasium either


@pytest.mark.parametrize("order", ["crutchenv first", "gymnasium first", "module-qualified id"])
def test_gymnasium_make_in_any_import_order(order):
    code = {
        "crutchenv first": "import crutchenv\nimport gymnasium as gym\nenv_id = 'CrutchGait-v0'",
        "gymnasium first": "import gymnasium as gym\nimport crutchenv\nenv_id = 'CrutchGait-v0'",
        "module-qualified id": "import gymnasium as gym\nenv_id = 'crutchenv:CrutchGait-v0'",
    }[order]
    report = _run(code + textwrap.dedent("""
        if ":" in env_id:    # gym.spec does not import the module; make does
            registered_light = True
        else:
            gym.spec(env_id)
            registered_light = "crutchenv.env" not in sys.modules
        env = gym.make(env_id, reference="stand")
        spec = env.spec
        obs, info = env.reset(seed=0)
        report(entry_point=spec.entry_point, steps=spec.max_episode_steps,
               registered_light=registered_light, obs=len(obs))
        """))
    assert report["entry_point"] == "crutchenv.env:CrutchGaitEnv"
    assert report["steps"] == 1000 and report["obs"] == 15
    assert report["registered_light"], "registration imported crutchenv.env"
    assert report["env"] and report["plugins_loaded"]


def test_register_envs_is_idempotent_and_the_hook_leaves():
    report = _run("""
        import crutchenv
        from crutchenv import registration
        hooked = registration._HOOK in sys.meta_path
        import importlib.util
        assert importlib.util.find_spec("gymnasium") is not None   # only asks
        hooked_after_find_spec = registration._HOOK in sys.meta_path
        import gymnasium
        registration.register_envs(); registration.register_envs()
        report(hooked=hooked and hooked_after_find_spec, hook_left=registration._HOOK is None,
               in_meta_path=any(isinstance(f, registration._RegisterAfterGymnasium)
                                for f in sys.meta_path),
               registered=registration.ENV_ID in gymnasium.registry)
        """)
    assert report["hooked"] and report["hook_left"] and not report["in_meta_path"]
    assert report["registered"] and not report["env"] and not report["plugins_loaded"]


def test_perturbations_sit_below_the_environment():
    """crutchenv.perturb (pushes, grounds, wrappers) imports no environment and no
    battery; the battery sits above the environment (issue 15: no import circle)."""
    report = _run("""
        import crutchenv.perturb
        report(battery="crutchenv.battery" in sys.modules)
        """)
    assert not report["env"] and not report["battery"], report
    report = _run("""
        import crutchenv.battery
        report(battery=True)
        """)
    assert report["env"], report
