"""The paper's published numbers, quoted once: Tables II (one experiment) and III (ten
experiments) of Hirota, Nakamura & Katayama, per controller config (`ft_ppi_experiment`:
the finite-time P-PI law (7) with gains (15); `ppi`: the traditional P-PI (2) with (14)).

Every other quote of them (the reproduction's side-by-side tables, the tuner's cost
references, the control study's bounds) comes from here; the documents' quotes must match
(`tests/test_repro.py` checks the control study's and the reproduction's tables)."""

from __future__ import annotations

#: Table II: settling time [s], mean residual [m], standard deviation [m] (the paper's
#: "[m^2]" is a misprint: docs/paper/errata.md), supplied mechanical energy (16) [J].
PAPER_TABLE_II: dict[str, dict[str, float]] = {
    "ft_ppi_experiment": {"settling_time_s": 0.27, "mean_residual_m": 2.32e-5,
                          "std_residual_m": 1.00e-5, "energy_j": 3.1559},
    "ppi": {"settling_time_s": 0.22, "mean_residual_m": 4.87e-5,
            "std_residual_m": 9.13e-6, "energy_j": 3.4207},
}
#: Table III, the mean of ten experiments: settling time [s], mean residual [m], standard
#: deviation [m].
PAPER_TABLE_III: dict[str, dict[str, float]] = {
    "ft_ppi_experiment": {"settling_time_s": 0.226, "mean_residual_m": 7.62e-5,
                          "std_residual_m": 1.14e-5},
    "ppi": {"settling_time_s": 0.211, "mean_residual_m": 3.13e-5, "std_residual_m": 1.10e-5},
}
