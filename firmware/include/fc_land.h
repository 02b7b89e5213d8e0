/*
 * fc_land: the flight controller's own landing after a command timeout, C99, for fc_core's
 * fc_land_fn. A port of the SITL emulator's landing controller (sitl/autopilot.py): no
 * position information, only the IMU and the joint encoders.
 *
 *   - Attitude: a complementary filter run from boot at every IMU sample (gyro integration with
 *     a slow accelerometer tilt correction, attitude_filter_gain_rad_s; 5 rad/s for the first
 *     second after boot while disarmed); gyro bias and accelerometer z bias calibrated at rest
 *     while disarmed (1 s averages).
 *   - Vertical velocity: the accelerometer's world-z specific force minus g, integrated from 0
 *     at the failsafe's start (the failsafe assumes slow flight).
 *   - Control, at every fc_step of the failsafe: a PI on the vertical velocity towards
 *     -descent_speed_mps (its integrator starts at the thrust of the last command, the hover
 *     feed-forward); the thrust divided by the tilt cosine (at least 0.7); a PID that turns
 *     body z towards world z with the yaw rate held at 0 (bandwidth att_bandwidth_rad_s, the
 *     integral's zero at a quarter of it absorbs a mis-modelled arm torque) plus the arm's
 *     gravity torque at the encoder angles as feed-forward; the nominal vehicle's mixer
 *     (torques and body-z thrust -> squared rotor speeds).
 *   - Landed: commanded thrust below detect_thrust_fraction of the weight and not descending
 *     (v_z > -descent_speed / 2) for detect_time_s: fc_land_control returns 1 (the core stops
 *     the motors and disarms).
 *
 * Use: fc_land_config_default (the SITL's nominal vehicle and FC gains) or fc_land_config_vehicle
 * for another vehicle; fc_land_init; fc_set_land_controller(&fc, fc_land_control, &land);
 * then at every IMU sample fc_land_imu and at every encoder reading fc_land_joints, before
 * fc_step. Units are in the names; body frame FLU, quaternions [w, x, y, z] (q_IB).
 */
#ifndef FC_LAND_H
#define FC_LAND_H

#include <stdint.h>

#include "fc_core.h"

typedef struct {
    float mass_kg, gravity_mps2;
    float inertia_diag_kgm2[3];  /* the vehicle's inertia about the base CoG, level, arm at 0 */
    float mixer_inv[4][4];       /* [tau_x, tau_y, tau_z (N m), thrust_z (N)] -> rotor speed^2 */
    float thrust_per_w2_n[4];    /* body-z thrust per (rad/s)^2 (the mixer's fourth row) */
    float arm_mass_kg;
    float p_br_body_m[3];        /* base CoG -> arm joint, in B */
    float p_ra_arm_m[3];         /* arm joint -> arm CoG, in the arm frame */
    float attitude_filter_gain_rad_s;
    float descent_speed_mps;
    float att_bandwidth_rad_s;
    float vel_gain_per_s, vel_int_gain_per_s2;
    float detect_thrust_fraction;
    uint32_t detect_time_us;
    float rotor_speed_min_rad_s, rotor_speed_max_rad_s;
} fc_land_config_t;

/* One rotor of a vehicle description: hub position (B), tilt about body x, spin sign
 * (reaction torque along the thrust axis), thrust and drag coefficients. */
typedef struct {
    float position_body_m[3];
    float tilt_deg;
    float spin_dir;
    float thrust_coeff_n_per_rad2_s2, drag_coeff_nm_per_rad2_s2;
} fc_rotor_geometry_t;

typedef struct {
    fc_land_config_t cfg;
    int have_q;
    float q_hat[4];             /* attitude estimate q_IB [w, x, y, z] */
    uint64_t t_boot_us, t_last_us;
    int have_last;
    float gyro_last_rad_s[3];
    float gyro_bias_rad_s[3], accel_z_bias_mps2;
    float eta_rad[2];
    /* the landing (active while the core's failsafe is) */
    int active;
    uint64_t fs_t0_us, t_ctrl_us;
    float v_z_mps, v_int, att_int[3], a_ff;
    int landed_pending;
    uint64_t landed_since_us;
    uint32_t imu_samples;
} fc_land_t;

/* Mixer and inertia from a vehicle's geometry (the plant's rotor wrench map, thesis 2-3/2-4).
 * Returns 0, or -1 if the mixer is singular. Gains: the SITL's (params/sitl/default.toml). */
int fc_land_config_vehicle(fc_land_config_t *c, const fc_rotor_geometry_t rotors[4], float base_mass_kg,
                           const float base_inertia_diag_kgm2[3], float arm_mass_kg,
                           const float arm_inertia_diag_kgm2[3], const float p_br_body_m[3],
                           const float p_ra_arm_m[3], float gravity_mps2);
/* The SITL's nominal vehicle (params/vehicle/sim_nominal.toml) and FC gains. */
void fc_land_config_default(fc_land_config_t *c);

void fc_land_init(fc_land_t *l, const fc_land_config_t *cfg);
/* One IMU sample (FC clock, body FLU); armed and in_failsafe: the core's state now. */
void fc_land_imu(fc_land_t *l, uint64_t t_us, const float gyro_rad_s[3], const float specific_force_mps2[3],
                 int armed, int in_failsafe);
void fc_land_joints(fc_land_t *l, const float eta_rad[2]);
/* The arm's gravity torque about the base CoG (B) at attitude q_IB and joint angles: the torque
 * the rotors must add to hold the attitude. */
void fc_land_arm_gravity_torque(const fc_land_config_t *c, const float q_wxyz[4], const float eta_rad[2],
                                float tau_nm[3]);
/* The fc_land_fn (ctx: an fc_land_t). */
int fc_land_control(void *ctx, const fc_t *fc, uint64_t now_us, float rotor_cmd_rad_s[4]);

#endif
