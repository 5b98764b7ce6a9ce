/* The simulated rig's plant and sensor in single precision; see sim_plant.h. */
#include "sim_plant.h"

#define SUBSTEP_US 250u

void sim_default_params(sim_params *p)
{
    p->m_kg = 0.12f;
    p->mu = 4.5f;
    p->g0 = 9.80665f;
    p->a = 21127.0f;
    p->b_m = 0.056464f;
    p->xi_star_m = 0.03f;
    p->sign = 1.0f;
    p->u_min = -10.0f;
    p->u_max = 10.0f;
    p->coil_tau_s = 0.0f;
    p->force_n = 0.0f;
    p->x1_0 = -5.0e-3f;
    p->x2_0 = 0.0f;
    p->noise_std_m = 4.32e-6f;
    p->quant_m = 0.0f;
    p->delay_samples = 0;
    p->seed = 1u;
}

void sim_init(sim_plant *s, const sim_params *p)
{
    s->p = *p;
    s->inv_ma = 1.0f / (p->m_kg * p->a);
    s->gap0 = p->b_m - p->xi_star_m;
    s->g = p->g0 - p->force_n / p->m_kg;
    s->floor_m = p->x1_0 < 0.0f ? p->x1_0 : 0.0f;
    s->x1 = p->x1_0;
    s->x2 = p->x2_0;
    s->ue = 0.0f;
    s->u = 0.0f;
    s->t_us = 0;
    s->rng = p->seed ? p->seed : 1u;
    s->held = 0.0f;
    s->have_held = 0;
}

/* e^-x for 0 <= x <= 1/2 (a sub-step over the lag): Taylor to x^6, error < 2e-7. */
static float exp_neg(float x)
{
    return 1.0f - x * (1.0f - x * (0.5f - x * (1.0f / 6.0f - x * (1.0f / 24.0f -
           x * (1.0f / 120.0f - x * (1.0f / 720.0f))))));
}

static float accel(const sim_plant *s, float x1, float x2, float c)
{
    float d = s->gap0 + s->p.sign * x1, d2 = d * d;
    return c / (d2 * d2) - s->g - s->p.mu * x2;
}

/* One RK4 step of h seconds, the effective input following u through the lag exactly
 * inside the step (plant.advance_rig). */
static void rk4(sim_plant *s, float h)
{
    float hh = 0.5f * h, x1 = s->x1, x2 = s->x2, u = s->u, du = 0.0f; /* no lag: ue = u */
    float e_half = 0.0f, e_full, c1, c2, c4, k1, k2, k3, k4, x1b, x2b, x1c, x2c, x1d, x2d;
    if (s->p.coil_tau_s > 0.0f) {
        float x = hh / s->p.coil_tau_s;
        e_half = x <= 0.5f ? exp_neg(x) : 0.0f; /* a lag under a sub-step: gone */
        du = s->ue - u;
    }
    e_full = e_half * e_half;
    c1 = (u + du) * s->inv_ma;
    c2 = (u + du * e_half) * s->inv_ma;
    c4 = (u + du * e_full) * s->inv_ma;
    k1 = accel(s, x1, x2, c1);
    x1b = x1 + hh * x2;
    x2b = x2 + hh * k1;
    k2 = accel(s, x1b, x2b, c2);
    x1c = x1 + hh * x2b;
    x2c = x2 + hh * k2;
    k3 = accel(s, x1c, x2c, c2);
    x1d = x1 + h * x2c;
    x2d = x2 + h * k3;
    k4 = accel(s, x1d, x2d, c4);
    x1 += h / 6.0f * ((x2 + x2d) + 2.0f * (x2b + x2c));
    x2 += h / 6.0f * ((k1 + k4) + 2.0f * (k2 + k3));
    if (x1 < s->floor_m) { /* resting on the support */
        x1 = s->floor_m;
        x2 = x2 > 0.0f ? x2 : 0.0f;
    }
    s->x1 = x1;
    s->x2 = x2;
    s->ue = u + du * e_full;
}

void sim_advance(sim_plant *s, uint64_t t_us)
{
    uint64_t dt, n, i;
    float h;
    if (t_us <= s->t_us) {
        return;
    }
    dt = t_us - s->t_us;
    n = (dt + SUBSTEP_US - 1u) / SUBSTEP_US;
    h = (float)(uint32_t)dt * 1e-6f / (float)(uint32_t)n;
    for (i = 0; i < n; ++i) {
        rk4(s, h);
    }
    s->t_us = t_us;
}

void sim_set_voltage(sim_plant *s, uint64_t t_us, float u)
{
    sim_advance(s, t_us);
    s->u = u > s->p.u_max ? s->p.u_max : u < s->p.u_min ? s->p.u_min : u;
}

static float normal(sim_plant *s)
{
    float sum = 0.0f;
    unsigned i;
    for (i = 0; i < 12u; ++i) {
        uint32_t x = s->rng;
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        s->rng = x;
        sum += (float)(x >> 8) * (1.0f / 16777216.0f);
    }
    return sum - 6.0f;
}

static float round_to(float y, float q)
{
    float k = y / q;
    int32_t n = (int32_t)(k >= 0.0f ? k + 0.5f : k - 0.5f);
    return q * (float)n;
}

float sim_measure(sim_plant *s, uint64_t t_us)
{
    float y, out;
    sim_advance(s, t_us);
    y = s->x1 + s->p.noise_std_m * normal(s);
    if (s->p.quant_m > 0.0f) {
        y = round_to(y, s->p.quant_m);
    }
    if (!s->p.delay_samples) {
        return y;
    }
    out = s->have_held ? s->held : y;
    s->held = y;
    s->have_held = 1;
    return out;
}
