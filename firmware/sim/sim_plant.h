/*
 * A simulated rig in single precision: the paper's plant (10) with Table I, the disc's
 * support, a first-order coil lag and the laser sensor (Gaussian noise, quantisation, one
 * sample of delay), the C twin of maglev_hil/plant.py (`advance_rig`) and
 * maglev_hil/sensor.py. sim_rig.c puts it behind the HAL's sensor and coil calls, so the
 * firmware closes the loop with a host without hardware (in QEMU, or on a board).
 *
 * Float only (the Cortex-M4F's FPU is single precision; -Wdouble-promotion proves it), no
 * libm: the noise is an Irwin-Hall sum of 12 uniforms of a xorshift32 stream (the same
 * sigma as numpy's normal, not the same stream, so a run is not bit for bit the Python
 * rig's).
 */
#ifndef SIM_PLANT_H
#define SIM_PLANT_H

#include <stdint.h>

typedef struct {
    float m_kg, mu, g0, a, b_m, xi_star_m; /* Table I and the set point */
    float sign;                /* +1: the gap as printed in (10); -1: an attracting coil */
    float u_min, u_max;        /* the driver's bounds [V] */
    float coil_tau_s;          /* the coil's lag (0: none) */
    float force_n;             /* a constant extra force along +x1 */
    float x1_0, x2_0;          /* the initial state; the support at min(x1_0, 0) */
    float noise_std_m, quant_m;
    uint8_t delay_samples;     /* 0 or 1 */
    uint32_t seed;
} sim_params;

typedef struct {
    sim_params p;
    float inv_ma, gap0, g, floor_m;
    float x1, x2, ue, u;       /* state, the effective input behind the lag, the command */
    uint64_t t_us;             /* the state's time */
    uint32_t rng;
    float held;                /* the delayed reading */
    uint8_t have_held;
} sim_plant;

/* Table I, x0 = (-5 mm, 0), noise 4.32 um: configs/plant/paper.yaml. */
void sim_default_params(sim_params *p);
void sim_init(sim_plant *s, const sim_params *p);
/* Advance to t_us under the voltage in force (RK4, sub-steps of at most 250 us). */
void sim_advance(sim_plant *s, uint64_t t_us);
/* From t_us on the driver applies u [V] (clamped to its bounds). */
void sim_set_voltage(sim_plant *s, uint64_t t_us, float u);
/* The sensor's reading of x1 at t_us [m]. */
float sim_measure(sim_plant *s, uint64_t t_us);

#endif /* SIM_PLANT_H */
