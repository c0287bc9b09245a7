"""Shared fixtures: the compiled crutch-gait models that several test modules use."""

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
