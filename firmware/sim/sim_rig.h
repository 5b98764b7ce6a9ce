/* The simulated rig behind fw_hal.h's sensor and coil calls (sim_rig.c). */
#ifndef SIM_RIG_H
#define SIM_RIG_H

#include <stdint.h>

/* The sensor noise's seed, before the first sample (default: SIM_SEED). */
void sim_rig_seed(uint32_t seed);

#endif /* SIM_RIG_H */
