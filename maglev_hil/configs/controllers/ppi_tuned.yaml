# Traditional P-PI (2), tuned by `maglev-hil tune` (CMA-ES) for rigs that differ from the model.
# The estimator's acceleration bias is fed into the implicit law's prediction
# (feed_bias): zero steady-state error under mismatch (docs/control-study.md).
name: ppi_tuned
law: ppi
gains: {k1: 74.6368, k2: 20.4156, k3: 497.101}
period_s: 0.001
discretization: implicit
bumpless: false
estimator:
  kind: kalman
  accel_std: 0.217428
  bias_std: 0.0230562
  feed_bias: true
uncertainty:   # the family it was tuned on; the pre-arm check simulates its corners
  m_rel: 0.1
  a_rel: 0.2
  mu_rel: 0.3
  gap_rel: 0.05
  force_rel: 0.01
  coil_tau_s: 0.001
  either_gap_sign: true   # tuned on rigs of both gap signs under this model
tuning:
  tool: maglev-hil tune
  optimiser: CMA-ES (pycma 4.6.0), popsize 10, in the logarithms of k1 k2 k3 accel_std bias_std, from the paper's gains
  command: "maglev-hil tune --controller-type ppi --period-s 1e-3 --noise-std 4.32e-6 --rigs 16 --seeds-per-rig 2 --out configs/controllers/ppi_tuned.yaml --evaluations 600"
  family: "20 rigs per gap sign (16 drawn with seed 1 in the box {'m_rel': 0.1, 'a_rel': 0.2, 'mu_rel': 0.3, 'gap_rel': 0.05, 'force_rel': 0.01, 'coil_tau_s': 0.001} + its 4 hardest corners) x 2 seed(s) x rig gap signs ['paper', 'attracting'] (one model), 3 s runs, residuals over 1.5..3 s; sensor noise 4.32e-06 m, quantisation 1e-06 m, delay 1; T = 0.001 s"
  cost: "1.0 worst settling/ref + 2.0 mean deviation/ref + 1.0 mean |mean residual|/ref + 0.1 mean energy/6e-3 J; refs = the issue's targets; any unstable run: penalty 1000"
  evaluations: 601
  seed: 1
  best_cost: 1.7813
  result: "stable 80, runs 80, worst_settling_s 0.102, mean_settling_s 0.06659, mean_deviation_m 5.22e-06, mean_abs_mean_residual_m 1.197e-08, mean_energy_j 0.0103 (search family; 317 s wall)"
