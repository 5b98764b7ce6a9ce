# Safety limits of the supervisor (maglev_hil/safety.py). Any key may be left out (defaults
# shown). A fault latches, commands 0 V on both coils (enable off) that same cycle, and stops
# the run with exit status 3. Before a run the limits are checked against what lies below
# them: wider than the plant config (input bounds, envelope), than the wire (coil voltage
# -32.768 .. 32.767 V) or a sensor timeout longer than the rig's watchdog is a config error.
voltage:
  min_v: -10.0          # the controller's output must lie in [min_v, max_v], else a fault;
  max_v: 10.0           #   inside the plant's input.u_min / u_max
  slew_v_per_s: 20000.0 # clamps |du/dt| (20 V per 1 ms cycle: never binds for the paper's laws)
position:
  x1_max_m: 0.01        # |measured x1| beyond this is a fault (at most the plant's envelope)
sensor:
  range_m: 0.025        # readings beyond the sensor's range are invalid
  # stuck: the reading stays within stuck_tolerance_m of where it last moved to for at least
  # stuck_s while the mean commanded voltage (averaged over blocks of stuck_s / 2) drifts by
  # more than stuck_drive_v. A disc the coil pushes must move; a disc at rest under a steady
  # command need not, so a quantised, noise-free sensor at rest never trips it. For the
  # paper's disc 50 uV of steady drive moves it ~27 um (0.54 m/V at the set point): far
  # beyond the tolerance, yet 2.4x the largest drift a 1 um-quantised, noise-free sensor at
  # rest showed with the shipped controllers. stuck_s: 0 turns the check off.
  stuck_s: 0.05
  stuck_tolerance_m: 0.5e-6  # below the 1 um quantisation and the wire's 2 um step: "unchanged"
  stuck_drive_v: 5.0e-5
  max_frame_age_s: 0.003  # a frame older than this when used is stale
  timeout_s: 0.004       # this long without a usable frame (missing or stale): sensor timeout,
                        #   counted in loop periods, skipped ones too (rounded up to whole
                        #   periods); at most the rig's watchdog (5 ms): at 1 kHz the host
                        #   notices silence 1 ms before the rig cuts the coils
