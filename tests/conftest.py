"""Shared fixtures: the paper's cases read from the shipped case files (session scope)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from stochsynth.workflow import load_case  # noqa: E402


@pytest.fixture(scope="session")
def pd_case():
    """Package delivery A (paper sec. 7.2), from ``cases/package_delivery.toml``."""
    return load_case("package_delivery")


@pytest.fixture(scope="session")
def car_park_case():
    """Car park (paper sec. 7.1), from ``cases/car_park.toml``."""
    return load_case("car_park")


@pytest.fixture(scope="session")
def hetero_case():
    """Package delivery with heterogeneous layers (paper sec. 7.3), the paper's grid relation."""
    return load_case("package_delivery_heterogeneous_paper")
