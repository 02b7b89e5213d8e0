/*
 * land_shim: fc_land as a shared library for the closed-loop test against the Python plant
 * (tests/firmware/test_fc_land.py, through ctypes). fc_land_control reads only the core's
 * failsafe start time and its last motor command: the shim holds a core with those two set.
 */
#include <string.h>

#include "fc_land.h"

static fc_t g_fc; /* test shim only: one core */

size_t shim_land_size(void) { return sizeof(fc_land_t); }

void shim_land_init(fc_land_t *l)
{
    fc_land_config_t c;
    fc_land_config_default(&c);
    fc_land_init(l, &c);
}

int shim_land_control(fc_land_t *l, uint64_t now_us, uint64_t failsafe_t0_us, const float w_last[4], float w[4])
{
    g_fc.failsafe_t0_us = failsafe_t0_us;
    memcpy(g_fc.rotor_cmd_rad_s, w_last, sizeof(g_fc.rotor_cmd_rad_s));
    memcpy(w, w_last, 4 * sizeof(float));
    return fc_land_control(l, &g_fc, now_us, w);
}

float shim_land_vz(const fc_land_t *l) { return l->v_z_mps; }
void shim_land_q(const fc_land_t *l, float q[4]) { memcpy(q, l->q_hat, 4 * sizeof(float)); }
