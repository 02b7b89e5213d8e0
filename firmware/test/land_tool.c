/*
 * land_tool: fc_land's configuration and arm gravity torque on stdout, for the comparison with
 * the SITL emulator's (tests/firmware/test_fc_land.py).
 *
 *   land_tool < lines      each input line "qw qx qy qz eta1 eta2" -> "tau_x tau_y tau_z" (N m)
 * The first output line is the default configuration as JSON (mixer_inv row major, inertia).
 */
#include <stdio.h>

#include "fc_land.h"

int main(void)
{
    fc_land_config_t c;
    fc_land_config_default(&c);
    printf("{\"mass_kg\": %.9g, \"inertia_diag_kgm2\": [%.9g, %.9g, %.9g], \"mixer_inv\": [", c.mass_kg,
           c.inertia_diag_kgm2[0], c.inertia_diag_kgm2[1], c.inertia_diag_kgm2[2]);
    for (int i = 0; i < 16; i++) printf("%s%.9g", i ? ", " : "", c.mixer_inv[i / 4][i % 4]);
    printf("]}\n");
    float q[4], eta[2], tau[3];
    while (scanf("%f %f %f %f %f %f", &q[0], &q[1], &q[2], &q[3], &eta[0], &eta[1]) == 6) {
        fc_land_arm_gravity_torque(&c, q, eta, tau);
        printf("%.9g %.9g %.9g\n", tau[0], tau[1], tau[2]);
    }
    return 0;
}
