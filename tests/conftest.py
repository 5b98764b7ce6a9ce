"""Shared fixtures: the shipped configs, and a rig whose disc rests on its support."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from maglev_hil.config import CONFIG_DIR, DEFAULT_PLANT, load_controller, load_plant

GAIN_SETS = ("ft_ppi_sim", "ft_ppi_experiment", "ppi")  # gains (13), (15), (14)


@pytest.fixture(scope="session")
def plant_cfg():
    return load_plant(DEFAULT_PLANT)


@pytest.fixture(scope="session")
def controllers():
    return {n: load_controller(CONFIG_DIR / "controllers" / f"{n}.yaml") for n in GAIN_SETS}


@pytest.fixture(scope="session")
def resting_rig_plant(tmp_path_factory) -> Path:
    """The packaged plant with a disc too heavy for its coil (1000 kg): it rests on its
    support whatever the host commands. A rig process with this plant (`maglev-hil rig
    --plant`) is for tests of what the link does (frames, refusals, drills, the watchdog, a
    second host): a stall of the shared machine cannot throw such a disc out of the
    envelope, so the test asserts its behaviour every time. The host keeps the packaged
    model; its controller saturates, which the supervisor allows."""
    d = yaml.safe_load(DEFAULT_PLANT.read_text())
    d["model"]["m_kg"] = 1000.0
    path = tmp_path_factory.mktemp("resting") / "resting.yaml"
    path.write_text(yaml.safe_dump(d))
    return path


@pytest.fixture(scope="session")
def resting_rig_cfg(resting_rig_plant):
    """The resting disc as the virtual rig's plant (`VirtualTransport(rig_plant=...)`, the
    main job's `--rig-plant`): for real-time tests of function (slots, threads, signals,
    telemetry), which a stall of the shared machine must not decide by throwing the disc."""
    from maglev_hil.config import load_rig_plant

    return load_rig_plant(resting_rig_plant)
