"""The pre-arm check: each of its known false acceptances and false refusals, turned.

A 0.3 s noise-free look on the model alone accepted limit cycles (a 10 ms dirty derivative,
coil-lag corners of 8 and 8.5 ms) and refused slow but stable gains (x 0.01); it could not
see a rig of the other gap sign. The check now looks 2 s, with the sensor's noise, at every
corner of the declared uncertainty (the gap sign included). Its wall time is a benchmark
figure (tools/bench_sign_family.py), not asserted here.
"""

from __future__ import annotations

import dataclasses

import pytest

from maglev_hil.cli import main as cli_main
from maglev_hil.config import CONFIG_DIR, ControllerConfig, PlantConfig, load_controller, load_plant
from maglev_hil.prearm import LIMIT_CYCLE_M, PrearmError, check

CTRL = CONFIG_DIR / "controllers"
PLANTS = sorted((CONFIG_DIR / "plant").glob("*.yaml"))


@pytest.fixture(scope="module")
def pc() -> PlantConfig:
    return load_plant(CONFIG_DIR / "plant" / "paper.yaml")


def ctrl(name: str) -> ControllerConfig:
    return load_controller(CTRL / f"{name}.yaml")


def old_default() -> ControllerConfig:
    """ft_ppi_tuned as it was before it was tuned on rigs of both gap signs (one sign's box):
    the config of the false acceptances the issue found."""
    cc = ctrl("ft_ppi_tuned")
    unc = {k: v for k, v in cc.uncertainty.items() if k != "either_gap_sign"}
    return dataclasses.replace(
        cc, gains=dataclasses.replace(cc.gains, k1=13.2944, k2=9.4505, k3=1.89573),
        estimator=dataclasses.replace(cc.estimator, accel_std=0.0424351, bias_std=0.00197177),
        uncertainty=unc)


def dirty(cc: ControllerConfig, tau_s: float) -> ControllerConfig:
    est = dataclasses.replace(cc.estimator, kind="dirty", tau_s=tau_s, feed_bias=False)
    return dataclasses.replace(cc, estimator=est)


def scaled(cc: ControllerConfig, f: float) -> ControllerConfig:
    g = cc.gains
    return dataclasses.replace(cc, gains=dataclasses.replace(g, k1=g.k1 * f, k2=g.k2 * f,
                                                             k3=g.k3 * f))


@pytest.mark.parametrize("name", ["old default", "ft_ppi_experiment"])
def test_a_10_ms_dirty_derivative_is_a_limit_cycle(pc, name):
    """Accepted by the 0.3 s look; it never settles ((15): 5 of 8 noisy runs did)."""
    cc = old_default() if name == "old default" else ctrl(name)
    cc = dataclasses.replace(dirty(cc, 0.010), uncertainty={})
    with pytest.raises(PrearmError, match="on the model keeps a limit cycle") as e:
        check(cc, pc, 1e-3)
    amplitude_mm = float(str(e.value).split("+-")[1].split(" mm")[0])
    assert amplitude_mm > 10 * LIMIT_CYCLE_M * 1e3


@pytest.mark.parametrize("lag_ms", [8.0, 8.5])
def test_coil_lag_corners_of_8_ms_are_limit_cycles(pc, lag_ms):
    cc = dataclasses.replace(old_default(), uncertainty={"coil_tau_s": lag_ms * 1e-3})
    with pytest.raises(PrearmError, match=f"coil lag {lag_ms:g} ms keeps a limit cycle"):
        check(cc, pc, 1e-3)


@pytest.mark.parametrize("name", ["ppi", "ft_ppi_experiment"])
def test_slow_but_stable_gains_are_a_warning_not_a_refusal(pc, name):
    """(14) and (15) with their gains x 0.01 settle in 15 s and 5 s: refused by the 0.3 s look."""
    rep = check(scaled(ctrl(name), 0.01), pc, 1e-3)
    assert len(rep.warnings) == 1 and "is slow: still approaching the set point" in \
        rep.warnings[0]


def test_the_explicit_paper_gains_diverge_at_once(tmp_path, capsys):
    bad = tmp_path / "explicit.yaml"
    bad.write_text((CTRL / "ft_ppi_sim.yaml").read_text().replace(
        "discretization: implicit", "discretization: explicit"))
    status = cli_main(["--transport", "virtual", "--free-run", "--controller", str(bad)])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2
    assert len(err) == 1 and "pre-arm check" in err[0] and "diverged" in err[0]
    assert "at t = 1 ms" in err[0] or "at t = 2 ms" in err[0]


def test_a_rig_of_the_other_gap_sign_is_a_corner(pc):
    """The old default: stable on the model and its 64 corners, diverging on attracting rigs
    under the printed-sign model."""
    old = old_default()
    assert check(old, pc, 1e-3).cases == 65
    with pytest.raises(PrearmError, match="the other gap sign diverged"):
        check(dataclasses.replace(old, uncertainty={**old.uncertainty, "either_gap_sign": True}),
              pc, 1e-3)


@pytest.mark.parametrize("plant", PLANTS, ids=lambda p: p.stem)
@pytest.mark.parametrize("path", sorted(CTRL.glob("*.yaml")), ids=lambda p: p.stem)
def test_every_shipped_pair_is_accepted(path, plant):
    cc = load_controller(path)
    rep = check(cc, load_plant(plant), cc.period_s)
    sign = 2 if cc.uncertainty.get("either_gap_sign") else 1
    edges = len([k for k, v in cc.uncertainty.items() if v and k != "either_gap_sign"])
    assert rep.cases == 1 + (sign * 2 ** edges if cc.uncertainty else 0)
    assert rep.warnings == () and rep.worst_settling_s < 0.27


def test_the_main_job_says_a_slow_config_is_slow(tmp_path, capsys):
    slow = tmp_path / "slow.yaml"
    slow.write_text((CTRL / "ppi.yaml").read_text().replace(
        "gains: {k1: 40.0, k2: 18.0, k3: 180.0}", "gains: {k1: 0.4, k2: 0.18, k3: 1.8}"))
    status = cli_main(["--transport", "virtual", "--free-run", "--duration", "0.05",
                       "--controller", str(slow)])
    err = capsys.readouterr().err
    assert status == 0
    assert "maglev-hil: warning: pre-arm check: ppi (implicit, T = 1 ms) on the model is " \
           "slow" in err
