import numpy as np
import pytest

from hamr_cosim.model import load_model


@pytest.fixture(scope="session")
def model():
    return load_model()


@pytest.fixture
def rng():
    return np.random.default_rng(20181213)


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory):
    """All our FMUs, built once per test session into a temporary folder."""
    from hamr_cosim.fmu.build import build_fmus

    return build_fmus(tmp_path_factory.mktemp("fmus"))
