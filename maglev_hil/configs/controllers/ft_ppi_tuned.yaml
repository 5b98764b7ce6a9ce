# Finite-time P-PI (7), alpha = 3/4, tuned by `maglev-hil tune` (CMA-ES) for rigs that differ from the model.
# The estimator's acceleration bias is fed into the implicit law's prediction
# (feed_bias): zero steady-state error under mismatch (docs/control-study.md).
name: ft_ppi_tuned
law: ft_ppi
alpha: 0.75
gains: {k1: 43.6773, k2: 0.520328, k3: 2.25101}
period_s: 0.001
discretization: implicit
bumpless: false
estimator:
  kind: kalman
  accel_std: 0.0460206
  bias_std: 0.00493421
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
  command: "maglev-hil tune --controller-type ft_ppi --period-s 1e-3 --noise-std 4.32e-6 --rigs 16 --seeds-per-rig 2 --out configs/controllers/ft_ppi_tuned.yaml --evaluations 600"
  family: "20 rigs per gap sign (16 drawn with seed 1 in the box {'m_rel': 0.1, 'a_rel': 0.2, 'mu_rel': 0.3, 'gap_rel': 0.05, 'force_rel': 0.01, 'coil_tau_s': 0.001} + its 4 hardest corners) x 2 seed(s) x rig gap signs ['paper', 'attracting'] (one model), 3 s runs, residuals over 1.5..3 s; sensor noise 4.32e-06 m, quantisation 1e-06 m, delay 1; T = 0.001 s"
  cost: "1.0 worst settling/ref + 2.0 mean deviation/ref + 1.0 mean |mean residual|/ref + 0.1 mean energy/6e-3 J; refs = the issue's targets; any unstable run: penalty 1000"
  evaluations: 601
  seed: 1
  best_cost: 2.30553
  result: "stable 80, runs 80, worst_settling_s 0.096, mean_settling_s 0.05909, mean_deviation_m 4.947e-06, mean_abs_mean_residual_m 9.677e-09, mean_energy_j 0.01781 (search family; 383 s wall)"
