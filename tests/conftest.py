"""Shared fixtures: the shipped configs."""

from __future__ import annotations

import pytest

from maglev_hil.config import CONFIG_DIR, DEFAULT_PLANT, load_controller, load_plant

GAIN_SETS = ("ft_ppi_sim", "ft_ppi_experiment", "ppi")  # gains (13), (15), (14)


@pytest.fixture(scope="session")
def plant_cfg():
    return load_plant(DEFAULT_PLANT)


@pytest.fixture(scope="session")
def controllers():
    return {n: load_controller(CONFIG_DIR / "controllers" / f"{n}.yaml") for n in GAIN_SETS}
