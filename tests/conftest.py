"""Shared fixtures: the compiled crutch-gait models and the one real low-SCI
gait solve that several test modules use."""

import numpy as np
import pytest

import crutchenv



@pytest.fixture(scope="session")
def model():
    """The reference model: low SCI, 75 kg, 1.80 m, plugin contact, flat ground."""
    return crutchenv.load_model()


@pytest.fixture
def rng():
    """A seeded random generator, so every failure is reproducible."""
    return np.random.default_rng(20240601)


@pytest.fixture(scope="session")
def low_solution_40():
    """ONE cold low-SCI solve (0.5 m/s, the default, 40 trapezoidal nodes, default key-pose
    guess, feasibility then effort stage; ~7 s), shared by the test modules.

    At the default options: planted contacts (``max_slide``; on so coarse a
    mesh the free-slip optimum is rough, the crutch tip skating after strike
    on intervals too long to resolve it).

    Treat it as read-only: warm-start from it, save copies of it, never mutate
    it.  Tests that need it to have converged assert that themselves.
    """
    from optimize.solve import Optimizer, SolveOptions
    return Optimizer(print_every=0).solve(SolveOptions(crutchenv.Body(sci="low"), nodes=40))


@pytest.fixture(scope="session")
def low_solution_40_file(low_solution_40, tmp_path_factory):
    """`low_solution_40` saved once as an .npz (a Path), for CLI tests."""
    return low_solution_40.save(tmp_path_factory.mktemp("solutions") / "low40.npz")
