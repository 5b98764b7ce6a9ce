# Traditional P-PI (2) for commissioning: arming a rig nobody has identified yet, under the
# identification excitation (`maglev-hil --excite`, `maglev-hil identify --transport`).
# These are ppi_tuned's gains before its re-tune on both gap signs (commit dff57f3:
# CMA-ES, 401 evaluations, the must-show box, lag <= 1 ms). They are kept here because they
# held every rig of tools/bench_identify.py's family, coil lag up to 4 ms on both gap signs,
# where the re-tuned ppi_tuned, ft_ppi_tuned, (14) and (15) each lose one to four of its 16
# rigs (lag 3.7-4 ms, one sample of delay); docs/commissioning.md. The declared range below
# is what the pre-arm check verifies: the box with lag <= 1 ms on either sign (no gain
# scaling of these holds the box's corners at 4 ms, measured).
name: ppi_commission
law: ppi
gains: {k1: 52.5098, k2: 10.4924, k3: 309.394}
period_s: 0.001
discretization: implicit
bumpless: false
estimator:
  kind: kalman
  accel_std: 0.28507
  bias_std: 0.0135026
  feed_bias: true
uncertainty:   # the pre-arm check simulates its corners
  m_rel: 0.1
  a_rel: 0.2
  mu_rel: 0.3
  gap_rel: 0.05
  force_rel: 0.01
  coil_tau_s: 0.001
  either_gap_sign: true
