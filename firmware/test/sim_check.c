/* The simulated rig's plant on the host, for tests/test_firmware.py: stdin lines
 * "T_US VOLTS [TAU_S]" apply VOLTS from T_US on (a first line with TAU_S sets the coil's
 * lag); each line prints "T_US x1 x2" of the state at T_US, before the change. Noise off. */
#include <stdio.h>

#include "sim_plant.h"

int main(void)
{
    sim_params p;
    sim_plant s;
    unsigned long long t;
    float u, tau;
    char line[128];
    int first = 1;
    sim_default_params(&p);
    p.noise_std_m = 0.0f;
    sim_init(&s, &p);
    while (fgets(line, sizeof line, stdin)) {
        int n = sscanf(line, "%llu %f %f", &t, &u, &tau);
        if (n < 2) {
            continue;
        }
        if (first && n == 3) {
            p.coil_tau_s = tau;
            sim_init(&s, &p);
        }
        first = 0;
        sim_advance(&s, (uint64_t)t);
        printf("%llu %.9e %.9e\n", t, (double)s.x1, (double)s.x2);
        sim_set_voltage(&s, (uint64_t)t, u);
    }
    return 0;
}
