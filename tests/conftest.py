import numpy as np
import pytest

import quadrl  # noqa: F401  (registers the environments)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
