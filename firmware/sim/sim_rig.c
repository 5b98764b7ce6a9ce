/*
 * The simulated rig behind the HAL's sensor and coil calls: the plant of sim_plant.c
 * advanced to the board's clock at each sample and each change of the coil voltage. With
 * a board's fw_hal_time_us this makes any board (QEMU's included) a rig a host can close
 * the loop with. Build-time parameters: SIM_SEED (or sim_rig_seed), SIM_NOISE_STD_M.
 */
#include "sim_rig.h"

#include "fw_hal.h"
#include "sim_plant.h"

#ifndef SIM_SEED
#define SIM_SEED 1u
#endif

static sim_plant plant;
static uint8_t started;
static uint32_t seed = SIM_SEED;
static sim_params params;
static uint8_t have_params;

void sim_rig_seed(uint32_t s)
{
    seed = s;
}

void sim_rig_params(const sim_params *p)
{
    params = *p;
    have_params = 1;
}

static void start(void)
{
    sim_params p;
    if (have_params) {
        p = params;
    } else {
        sim_default_params(&p);
    }
    p.seed = seed;
#ifdef SIM_NOISE_STD_M
    p.noise_std_m = SIM_NOISE_STD_M;
#endif
    sim_init(&plant, &p);
    plant.t_us = fw_hal_time_us();
    started = 1;
}

unsigned fw_hal_sensor_read(int32_t *upper_nm, int32_t *lower_nm)
{
    float y;
    if (!started) {
        start();
    }
    y = sim_measure(&plant, fw_hal_time_us());
    y = y > 1.0f ? 1.0f : y < -1.0f ? -1.0f : y; /* beyond the sensor's range either way */
    *upper_nm = (int32_t)(y * 1e9f);
    *lower_nm = 0;
    return FW_HAS_UPPER;
}

void fw_hal_coil_write(int16_t upper_mv, int16_t lower_mv)
{
    (void)lower_mv; /* the paper's rig: one coil */
    if (!started) {
        start();
    }
    sim_set_voltage(&plant, fw_hal_time_us(), (float)upper_mv * 1e-3f);
}
