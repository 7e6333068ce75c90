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
def built_fmus():
    """All our FMUs, built (or found up to date) once per test session."""
    from hamr_cosim.fmu.build import build_fmus

    return build_fmus()  # into fmus/build; FMUs whose GUID (a hash of their inputs) matches are reused


@pytest.fixture(scope="session")
def built_fmus3():
    """The FMI 3.0 variants of our FMUs (fmus/build/fmi3), built or found up to date once per session."""
    from hamr_cosim.fmu.build import build_fmus

    return build_fmus(fmi=3)


@pytest.fixture(scope="session")
def built_me():
    """The Model Exchange variants of the circuits that are ODEs, FMI 2.0 and 3.0: {fmi version: {name: path}}."""
    from hamr_cosim.fmu.build import build_fmus

    return {fmi: build_fmus(fmi=fmi, interface="me") for fmi in (2, 3)}
