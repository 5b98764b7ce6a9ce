"""`maglev-hil identify`: it recovers generated rigs within the issue's bounds (both gap
signs, with coil lag and sensor delay), writes configs the loaders and the pre-arm check
accept, and a bad recording is one line and exit status 2."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from maglev_hil import cli, exitcodes, identify, records
from maglev_hil.config import (
    CONFIG_DIR,
    DEFAULT_PLANT,
    PlantConfig,
    load_controller,
    load_plant,
    load_rig_plant,
    read_yaml,
)
from maglev_hil.sim import RunSpec, simulate

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))
from bench_identify import passes  # noqa: E402

MODEL = load_plant(DEFAULT_PLANT)
PPI_COMMISSION = load_controller(CONFIG_DIR / "controllers" / "ppi_commission.yaml")
DURATION_S = 3.0  # enough for the bounds at these noise levels; keeps each test to seconds


def rig(sign: str, tau_s: float, delay: int, noise_m: float, *, m: float = 1.06,
        a: float = 0.88, mu: float = 1.2, gap: float = 1.03, force: float = 0.006
        ) -> PlantConfig:
    """A rig off the model by the given factors (force: a fraction of m g0)."""
    p = MODEL.params
    params = dataclasses.replace(p, m_kg=p.m_kg * m, a=p.a * a, mu=p.mu * mu,
                                 b_m=p.xi_star_m + p.gap0_m * gap, gap_sign=sign)  # type: ignore[arg-type]
    sensor = dataclasses.replace(MODEL.sensor, noise_std_m=noise_m, quantization_m=1e-6,
                                 delay_samples=delay)
    return dataclasses.replace(MODEL, params=params, sensor=sensor, coil_tau_s=tau_s,
                               force_n=force * p.m_kg * p.g0_mps2, source=f"{sign} rig")


def run(r: PlantConfig, seed: int = 3, duration: float = DURATION_S):
    n = int(round(duration / 1e-3)) + 1
    rec = simulate(MODEL, PPI_COMMISSION, RunSpec(duration_s=duration, seed=seed,
                                             noise_std_m=r.sensor.noise_std_m),
                   r, excitation=identify.excitation(n, seed))
    assert not rec.diverged
    return rec


@pytest.mark.parametrize("case", [("attracting", 2.0e-3, 1, 5e-6), ("paper", 1.0e-3, 0, 8e-6)],
                         ids=str)
def test_identify_recovers_a_rig(case):
    """Both gap signs, a lag, with and without delay; the mass is given as weighed."""
    r = rig(*case)
    rec = run(r)
    est = identify.identify(identify.Record(rec.t, rec.y, rec.u), MODEL, mass_kg=r.params.m_kg)
    ok = passes(r, est)  # the benchmark's bounds: the must-show
    assert all(ok.values()), (ok, est)
    # the figures' own uncertainty is honest: each estimate within 4 of its deviations
    assert abs(est.a.value - r.params.a) <= 4 * est.a.std + 1e-9, est.a
    assert abs(est.b_m.value - r.params.b_m) <= 4 * est.b_m.std, est.b_m
    assert est.margins["gap_sign"] > 100 and est.margins["delay"] > 10, est.margins


def test_recognises_no_lag_and_no_force():
    """The model itself, recorded: no lag, no force, the Table I figures."""
    r = dataclasses.replace(rig("paper", 0.0, 0, 4.32e-6, m=1, a=1, mu=1, gap=1, force=0),
                            force_n=0.0)
    rec = run(r, seed=5)
    est = identify.identify(identify.Record(rec.t, rec.y, rec.u), MODEL)
    assert est.coil_tau_s.value == 0.0
    assert abs(est.force_n.value) <= 4 * est.force_n.std
    assert abs(est.a.value / 21127.0 - 1.0) < 0.01 and abs(est.mu.value / 4.5 - 1) < 0.05


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A main-job-style record (.npz of the record schema) of an attracting rig."""
    from maglev_hil.commands.simulate import to_records

    r = rig("attracting", 1.5e-3, 1, 6e-6)
    path = tmp_path_factory.mktemp("identify") / "arm.npz"
    records.save(to_records(run(r, seed=9)), path)
    return r, path


def test_cli_writes_configs_the_loaders_and_the_prearm_check_accept(recording, tmp_path,
                                                                   capsys):
    from maglev_hil.prearm import check

    r, path = recording
    out = tmp_path / "rig.yaml"
    status = cli.main(["identify", str(path), "--mass-kg", str(r.params.m_kg), "--out",
                       str(out), "--json", "--quiet"])
    captured = capsys.readouterr()
    assert status == exitcodes.OK, captured.err
    doc = json.loads(captured.out)
    assert doc["gap_sign"] == "attracting" and doc["delay_samples"] == 1
    assert abs(doc["coil_tau_s"]["value"] - 1.5e-3) < 0.3e-3
    plant = load_plant(out)
    assert plant.params.gap_sign == "attracting" and plant.sensor.delay_samples == 1
    assert plant.params.a == pytest.approx(doc["a"]["value"], rel=1e-6)
    rig_file = load_rig_plant(out.with_name("rig.rig.yaml"))
    assert rig_file.coil_tau_s == pytest.approx(doc["coil_tau_s"]["value"], rel=1e-3)
    assert rig_file.force_n == pytest.approx(doc["force_n"]["value"], rel=1e-3)
    # the declared range pasted into a controller config: it loads, and the pre-arm check
    # simulates its corners on the identified model
    unc = read_yaml(out.with_name("rig.uncertainty.yaml"))["uncertainty"]
    assert unc == doc["uncertainty"] and unc["coil_tau_s"] > doc["coil_tau_s"]["value"]
    text = (CONFIG_DIR / "controllers" / "ppi_tuned.yaml").read_text()
    head = text.split("uncertainty:")[0]
    cfg = tmp_path / "ctrl.yaml"
    cfg.write_text(head + "uncertainty:\n"
                   + "".join(f"  {k}: {str(v).lower()}\n" for k, v in unc.items()))
    cc = load_controller(cfg)
    assert dict(cc.uncertainty)["a_rel"] == unc["a_rel"] and unc["either_gap_sign"] is False
    report = check(cc, plant, 1e-3)
    assert report.cases > 1


def test_cli_summary_names_every_parameter(tmp_path, capsys):
    """The human summary, on a short record (t, y, u only): every parameter with its +-."""
    rec = run(rig("paper", 1e-3, 0, 4e-6), seed=2, duration=0.6)
    path = tmp_path / "short.npz"
    np.savez(path, t=rec.t, y=rec.y, u=rec.u)
    assert cli.main(["identify", str(path), "--quiet"]) == exitcodes.OK
    out = capsys.readouterr().out
    for word in ("gap sign", "sensor delay", "coil constant a", "coil offset b", "friction mu",
                 "coil lag tau", "sensor noise", "constant force", "+-"):
        assert word in out, out


def _bad(tmp_path, name: str, content: bytes | None) -> str:
    p = tmp_path / name
    if content is not None:
        p.write_bytes(content)
    return str(p)


@pytest.mark.parametrize("name, content, says", [
    ("missing.npz", None, "no such file"),
    ("corrupt.npz", b"PK\x03\x04 not really a zip", "cannot read"),
    ("text.csv", b"a,b,c\n1,2,3\n", "not a maglev-hil record"),
    ("run.txt", b"t y u\n", "unknown format"),
])
def test_a_bad_recording_is_one_line_and_status_2(tmp_path, capsys, name, content, says):
    status = cli.main(["identify", _bad(tmp_path, name, content), "--quiet"])
    err = capsys.readouterr().err
    assert status == exitcodes.BAD_INPUT
    assert len(err.strip().splitlines()) == 1 and says in err and "Traceback" not in err, err


def test_too_short_or_keyless_npz_is_refused(tmp_path, capsys):
    short = tmp_path / "short.npz"
    np.savez(short, t=np.arange(50) * 1e-3, y=np.zeros(50), u=np.zeros(50))
    other = tmp_path / "other.npz"
    np.savez(other, q=np.zeros(3))
    for path, says in ((short, "usable samples"), (other, "t, y, u")):
        assert cli.main(["identify", str(path), "--quiet"]) == exitcodes.BAD_INPUT
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and says in err, err


def test_a_record_without_a_levitating_disc_is_refused(tmp_path, capsys):
    """A disc resting on its support under an excited command: no rig (10) explains it."""
    n = 400
    rng = np.random.default_rng(1)
    path = tmp_path / "resting.npz"
    np.savez(path, t=np.arange(n) * 1e-3, y=-5e-3 + 4e-6 * rng.standard_normal(n),
             u=0.0122 + identify.excitation(n, 1))
    assert cli.main(["identify", str(path), "--quiet"]) == exitcodes.BAD_INPUT
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "no levitating rig" in err, err


def test_live_mode_runs_the_excited_main_job_then_identifies(tmp_path):
    """`identify --transport virtual`: the mismatched virtual rig, 3 s, free-run."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "maglev_hil", "identify", "--transport",
                           "virtual", "--free-run", "--rig-plant", "mismatched", "--duration",
                           "3", "--mass-kg", "0.1296", "--json", "--quiet", "--log",
                           str(tmp_path / "live.npz")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    doc = json.loads(proc.stdout)  # one object: the run's summary went to stderr
    truth = load_rig_plant(CONFIG_DIR / "rigs" / "mismatched.yaml")
    assert doc["gap_sign"] == "paper" and doc["delay_samples"] == 1
    assert abs(doc["a"]["value"] / truth.params.a - 1) < 0.05
    assert abs(doc["coil_tau_s"]["value"] - truth.coil_tau_s) < 0.3e-3
    assert abs(doc["b_m"]["value"] / truth.params.b_m - 1) < 0.02
    assert (tmp_path / "live.npz").is_file()
