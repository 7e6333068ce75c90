import numpy as np
import pytest

from hamr_cosim.model import load_model


@pytest.fixture(scope="session")
def model():
    return load_model()


@pytest.fixture
def rng():
    return np.random.default_rng(20181213)
