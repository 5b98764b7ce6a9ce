/* The simulated rig behind fw_hal.h's sensor and coil calls (sim_rig.c). */
#ifndef SIM_RIG_H
#define SIM_RIG_H

#include <stdint.h>

#include "sim_plant.h"

/* The sensor noise's seed, before the first sample (default: SIM_SEED). */
void sim_rig_seed(uint32_t seed);
/* The rig's parameters, before the first sample (default: sim_default_params). */
void sim_rig_params(const sim_params *p);

#endif /* SIM_RIG_H */
