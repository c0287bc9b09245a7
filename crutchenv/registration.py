"""Registration of ``CrutchGait-v0`` with Gymnasium, without importing the environment.

Gymnasium registers its own environments by id and a *string* entry point
(``"gymnasium.envs.classic_control.cartpole:CartPoleEnv"``): the module of the
environment is imported by ``gymnasium.make``, not at registration.  This module
does the same for ``crutchenv.env:CrutchGaitEnv``, so registering costs only the
import of gymnasium itself, and ``import crutchenv`` imports no gymnasium at all:

- if gymnasium is already imported when crutchenv is, :func:`register_envs` runs
  at once (``gymnasium.make("crutchenv:CrutchGait-v0")`` imports crutchenv this
  way: the module-qualified id works in any process, without a prior import);
- otherwise :func:`register_when_imported` leaves a hook in ``sys.meta_path``
  that calls :func:`register_envs` right after gymnasium's own import finishes,
  so ``import crutchenv`` then ``import gymnasium; gymnasium.make("CrutchGait-v0")``
  works too.  The hook removes itself then; it answers for no other module.

Gymnasium 1.x has no plugin mechanism (0.26-0.29 called the functions of the
``gymnasium.envs`` entry-point group when gymnasium was imported; 1.0 removed
that).  The project still declares :func:`register_envs` in that group (for
tools that list entry points, and for gymnasium 0.x), but with gymnasium 1.x a
process must import crutchenv, or name the module in the id, before
``gymnasium.make("CrutchGait-v0")``.
"""

from __future__ import annotations

import sys
import warnings

ENV_ID = "CrutchGait-v0"
ENTRY_POINT = "crutchenv.env:CrutchGaitEnv"
MAX_EPISODE_STEPS = 1000   # 10 s at the default 100 Hz control


def register_envs() -> None:
    """Register ``CrutchGait-v0`` with Gymnasium (idempotent): entry point
    ``crutchenv.env:CrutchGaitEnv`` (imported by ``gymnasium.make``),
    ``MAX_EPISODE_STEPS`` steps per episode."""
    import gymnasium

    if ENV_ID in gymnasium.registry:
        return
    gymnasium.register(id=ENV_ID, entry_point=ENTRY_POINT,
                       max_episode_steps=MAX_EPISODE_STEPS)


class _RegisterAfterGymnasium:
    """A ``sys.meta_path`` finder that answers only for ``gymnasium``: it finds
    the real spec with the other finders and makes its loader call
    :func:`register_envs` after gymnasium's module has executed."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname != "gymnasium":
            return None
        # The hook stays until gymnasium has executed: a find_spec("gymnasium")
        # that only asks whether it is installed must not use it up.
        for finder in sys.meta_path:
            find = getattr(finder, "find_spec", None)
            if finder is self or find is None:
                continue
            spec = find(fullname, path, target)
            if spec is not None:
                break
        else:
            return None    # not installed: the import fails as it would have
        loader = spec.loader
        exec_module = getattr(loader, "exec_module", None)
        if exec_module is None:
            return spec

        def exec_then_register(module):
            exec_module(module)
            _remove_hook()
            try:
                register_envs()
            except Exception as exc:  # never break gymnasium's own import
                warnings.warn(f"crutchenv could not register {ENV_ID} with gymnasium: "
                              f"{type(exc).__name__}: {exc}", RuntimeWarning, stacklevel=2)

        loader.exec_module = exec_then_register   # this spec's own loader instance
        return spec


_HOOK: _RegisterAfterGymnasium | None = None


def _remove_hook() -> None:
    global _HOOK
    if _HOOK is not None:
        try:
            sys.meta_path.remove(_HOOK)
        except ValueError:
            pass
        _HOOK = None


def register_when_imported() -> None:
    """Register now if gymnasium is imported, else as soon as it is (see the
    module docstring).  Imports nothing; idempotent."""
    global _HOOK
    if "gymnasium" in sys.modules:
        try:
            register_envs()
        except Exception as exc:  # a broken gymnasium must not break `import crutchenv`
            warnings.warn(f"crutchenv could not register {ENV_ID} with gymnasium: "
                          f"{type(exc).__name__}: {exc}", RuntimeWarning, stacklevel=2)
    elif _HOOK is None:
        _HOOK = _RegisterAfterGymnasium()
        sys.meta_path.insert(0, _HOOK)


__all__ = ["ENV_ID", "ENTRY_POINT", "MAX_EPISODE_STEPS", "register_envs",
           "register_when_imported"]
