/* fc_land: see fc_land.h. Plain C99, no allocation, no OS calls. */
#include "fc_land.h"

#include <math.h>
#include <string.h>

#define BOOT_FILTER_GAIN_RAD_S 5.0f
#define BOOT_FILTER_TIME_US 1000000u
#define DEG2RAD 0.017453292519943295f

static float clampf(float x, float lo, float hi) { return x < lo ? lo : (x > hi ? hi : x); }

/* 4x4 inverse by Gauss-Jordan with partial pivoting; -1 if singular */
static int invert4(const double a_in[4][4], float out[4][4])
{
    double a[4][8];
    for (int i = 0; i < 4; i++)
        for (int j = 0; j < 8; j++) a[i][j] = j < 4 ? a_in[i][j] : (j - 4 == i ? 1.0 : 0.0);
    for (int c = 0; c < 4; c++) {
        int p = c;
        for (int r = c + 1; r < 4; r++)
            if (fabs(a[r][c]) > fabs(a[p][c])) p = r;
        if (fabs(a[p][c]) < 1e-30) return -1;
        for (int j = 0; j < 8; j++) {
            double t = a[c][j];
            a[c][j] = a[p][j];
            a[p][j] = t;
        }
        double d = a[c][c];
        for (int j = 0; j < 8; j++) a[c][j] /= d;
        for (int r = 0; r < 4; r++) {
            if (r == c) continue;
            double f = a[r][c];
            for (int j = 0; j < 8; j++) a[r][j] -= f * a[c][j];
        }
    }
    for (int i = 0; i < 4; i++)
        for (int j = 0; j < 4; j++) out[i][j] = (float)a[i][j + 4];
    return 0;
}

/* R_BA(eta) p = R_y(eta1) R_x(eta2) p */
static void arm_rotate(const float eta[2], const float p[3], float out[3])
{
    float c1 = cosf(eta[0]), s1 = sinf(eta[0]), c2 = cosf(eta[1]), s2 = sinf(eta[1]);
    float x = p[0], y = c2 * p[1] - s2 * p[2], z = s2 * p[1] + c2 * p[2]; /* R_x(eta2) */
    out[0] = c1 * x + s1 * z;                                            /* R_y(eta1) */
    out[1] = y;
    out[2] = -s1 * x + c1 * z;
}

int fc_land_config_vehicle(fc_land_config_t *c, const fc_rotor_geometry_t rotors[4], float base_mass_kg,
                           const float base_inertia_diag_kgm2[3], float arm_mass_kg,
                           const float arm_inertia_diag_kgm2[3], const float p_br_body_m[3],
                           const float p_ra_arm_m[3], float gravity_mps2)
{
    memset(c, 0, sizeof(*c));
    c->mass_kg = base_mass_kg + arm_mass_kg;
    c->gravity_mps2 = gravity_mps2;
    c->arm_mass_kg = arm_mass_kg;
    memcpy(c->p_br_body_m, p_br_body_m, sizeof(c->p_br_body_m));
    memcpy(c->p_ra_arm_m, p_ra_arm_m, sizeof(c->p_ra_arm_m));
    /* rows: torque x, y, z and body-z force per w^2 (sitl/rotors.py's wrench map, rows 0-2, 5) */
    double g[4][4];
    for (int i = 0; i < 4; i++) {
        const fc_rotor_geometry_t *r = &rotors[i];
        double th = (double)r->tilt_deg * (double)DEG2RAD;
        double ax = 0.0, ay = sin(th), az = cos(th), b = r->thrust_coeff_n_per_rad2_s2;
        double fx = b * ax, fy = b * ay, fz = b * az, nd = (double)r->spin_dir * r->drag_coeff_nm_per_rad2_s2;
        double px = r->position_body_m[0], py = r->position_body_m[1], pz = r->position_body_m[2];
        g[0][i] = py * fz - pz * fy + nd * ax;
        g[1][i] = pz * fx - px * fz + nd * ay;
        g[2][i] = px * fy - py * fx + nd * az;
        g[3][i] = fz;
        c->thrust_per_w2_n[i] = (float)fz;
    }
    if (invert4(g, c->mixer_inv)) return -1;
    /* inertia about the base CoG with the arm at 0: base + arm + the arm's mass at its CoG */
    float eta0[2] = {0.0f, 0.0f}, s[3], r[3];
    arm_rotate(eta0, p_ra_arm_m, s);
    for (int k = 0; k < 3; k++) r[k] = p_br_body_m[k] + s[k];
    float rr = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
    for (int k = 0; k < 3; k++)
        c->inertia_diag_kgm2[k] = base_inertia_diag_kgm2[k] + arm_inertia_diag_kgm2[k] + arm_mass_kg * (rr - r[k] * r[k]);
    /* the SITL's flight-controller gains (params/sitl/default.toml [flight_controller]) */
    c->attitude_filter_gain_rad_s = 0.3f;
    c->descent_speed_mps = 0.4f;
    c->att_bandwidth_rad_s = 12.0f;
    c->vel_gain_per_s = 3.0f;
    c->vel_int_gain_per_s2 = 2.0f;
    c->detect_thrust_fraction = 0.9f;
    c->detect_time_us = 500000u;
    c->rotor_speed_min_rad_s = 0.0f;
    c->rotor_speed_max_rad_s = 2000.0f;
    return 0;
}

void fc_land_config_default(fc_land_config_t *c)
{
    /* params/vehicle/sim_nominal.toml: rotors 1 front-left CCW, 2 back-right CCW, 3 front-right CW,
     * 4 back-left CW */
    static const fc_rotor_geometry_t rotors[4] = {
        {{0.09f, 0.09f, 0.0f}, -15.0f, -1.0f, 2.5e-6f, 4.0e-8f},
        {{-0.09f, -0.09f, 0.0f}, 15.0f, -1.0f, 2.5e-6f, 4.0e-8f},
        {{0.09f, -0.09f, 0.0f}, 15.0f, 1.0f, 2.5e-6f, 4.0e-8f},
        {{-0.09f, 0.09f, 0.0f}, -15.0f, 1.0f, 2.5e-6f, 4.0e-8f},
    };
    static const float ib[3] = {0.00254f, 0.00220f, 0.00515f}, ia[3] = {0.001f, 0.001f, 0.001f};
    static const float pbr[3] = {0.045f, 0.0f, -0.01f}, pra[3] = {0.075f, 0.0f, 0.0f};
    (void)fc_land_config_vehicle(c, rotors, 0.775f, ib, 0.2f, ia, pbr, pra, 9.81f);
}

void fc_land_init(fc_land_t *l, const fc_land_config_t *cfg)
{
    memset(l, 0, sizeof(*l));
    l->cfg = *cfg;
    l->q_hat[0] = 1.0f;
}

void fc_land_joints(fc_land_t *l, const float eta_rad[2])
{
    if (isfinite(eta_rad[0]) && isfinite(eta_rad[1])) {
        l->eta_rad[0] = eta_rad[0];
        l->eta_rad[1] = eta_rad[1];
    }
}

/* body "up": R_IB^T e_z (third row of R_IB) */
static void up_body(const float q[4], float u[3])
{
    float qw = q[0], qx = q[1], qy = q[2], qz = q[3];
    u[0] = 2.0f * (qx * qz - qw * qy);
    u[1] = 2.0f * (qy * qz + qw * qx);
    u[2] = 1.0f - 2.0f * (qx * qx + qy * qy);
}

void fc_land_arm_gravity_torque(const fc_land_config_t *c, const float q[4], const float eta[2], float tau[3])
{
    float s[3], r[3], u[3];
    arm_rotate(eta, c->p_ra_arm_m, s);
    for (int k = 0; k < 3; k++) r[k] = c->p_br_body_m[k] + s[k];
    up_body(q, u);
    float mg = c->arm_mass_kg * c->gravity_mps2; /* the arm's weight pulls along -u at r */
    tau[0] = mg * (r[1] * u[2] - r[2] * u[1]);
    tau[1] = mg * (r[2] * u[0] - r[0] * u[2]);
    tau[2] = mg * (r[0] * u[1] - r[1] * u[0]);
}

static void boot_attitude(fc_land_t *l, uint64_t t_us, const float f[3])
{
    float fn = sqrtf(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]);
    l->have_q = 1;
    l->t_boot_us = t_us;
    if (fn < 1e-6f) {
        l->q_hat[0] = 1.0f;
        l->q_hat[1] = l->q_hat[2] = l->q_hat[3] = 0.0f;
        return;
    }
    float roll = atan2f(f[1], f[2]), pitch = atan2f(-f[0], sqrtf(f[1] * f[1] + f[2] * f[2]));
    float cr = cosf(0.5f * roll), sr = sinf(0.5f * roll), cp = cosf(0.5f * pitch), sp = sinf(0.5f * pitch);
    l->q_hat[0] = cp * cr;
    l->q_hat[1] = cp * sr;
    l->q_hat[2] = sp * cr;
    l->q_hat[3] = -sp * sr;
}

void fc_land_imu(fc_land_t *l, uint64_t t_us, const float gyro[3], const float f[3], int armed, int in_failsafe)
{
    const fc_land_config_t *c = &l->cfg;
    if (!in_failsafe) l->active = 0;
    l->imu_samples++;
    uint64_t t_prev = l->t_last_us;
    int had_prev = l->have_last;
    l->t_last_us = t_us;
    l->have_last = 1;
    memcpy(l->gyro_last_rad_s, gyro, sizeof(l->gyro_last_rad_s));
    if (!l->have_q) {
        boot_attitude(l, t_us, f);
        return;
    }
    if (!had_prev || t_us <= t_prev) return;
    float dt = (float)(t_us - t_prev) * 1e-6f;
    float *bg = l->gyro_bias_rad_s;
    float wx = gyro[0] - bg[0], wy = gyro[1] - bg[1], wz = gyro[2] - bg[2];
    float fn = sqrtf(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]), g = c->gravity_mps2;
    float u[3];
    up_body(l->q_hat, u);
    if (0.5f * g < fn && fn < 1.5f * g) {
        float gain = c->attitude_filter_gain_rad_s;
        if (t_us - l->t_boot_us < BOOT_FILTER_TIME_US && !armed && gain < BOOT_FILTER_GAIN_RAD_S)
            gain = BOOT_FILTER_GAIN_RAD_S;
        float k = gain / fn, ax = f[0] * k, ay = f[1] * k, az = f[2] * k;
        wx += ay * u[2] - az * u[1];
        wy += az * u[0] - ax * u[2];
        wz += ax * u[1] - ay * u[0];
    }
    /* q <- q * exp(dt w / 2) */
    float th = dt * sqrtf(wx * wx + wy * wy + wz * wz), cc, kk;
    if (th < 1e-9f) {
        cc = 1.0f;
        kk = 0.5f * dt;
    } else {
        cc = cosf(0.5f * th);
        kk = sinf(0.5f * th) / th * dt;
    }
    float dx = kk * wx, dy = kk * wy, dz = kk * wz;
    float qw = l->q_hat[0], qx = l->q_hat[1], qy = l->q_hat[2], qz = l->q_hat[3];
    float nw = qw * cc - qx * dx - qy * dy - qz * dz;
    float nx = qw * dx + qx * cc + qy * dz - qz * dy;
    float ny = qw * dy - qx * dz + qy * cc + qz * dx;
    float nz = qw * dz + qx * dy - qy * dx + qz * cc;
    float n = 1.0f / sqrtf(nw * nw + nx * nx + ny * ny + nz * nz);
    l->q_hat[0] = nw * n;
    l->q_hat[1] = nx * n;
    l->q_hat[2] = ny * n;
    l->q_hat[3] = nz * n;
    /* gyro bias and accelerometer z bias at rest while disarmed (1 s averages) */
    float rx = gyro[0] - bg[0], ry = gyro[1] - bg[1], rz = gyro[2] - bg[2];
    if (!armed && rx * rx + ry * ry + rz * rz < 0.05f * 0.05f && fabsf(fn - g) < 0.5f) {
        float a = dt < 1.0f ? dt : 1.0f;
        l->accel_z_bias_mps2 += a * ((fn - g) - l->accel_z_bias_mps2);
        bg[0] += a * rx;
        bg[1] += a * ry;
        bg[2] += a * rz;
    }
    if (l->active) {
        up_body(l->q_hat, u);
        float az_world = u[0] * f[0] + u[1] * f[1] + u[2] * (f[2] - l->accel_z_bias_mps2);
        l->v_z_mps += dt * (az_world - g);
    }
}

static float commanded_thrust(const fc_land_config_t *c, const float w[4])
{
    float t = 0.0f;
    for (int i = 0; i < 4; i++) t += c->thrust_per_w2_n[i] * w[i] * w[i];
    return t;
}

static void start_landing(fc_land_t *l, const fc_t *fc, uint64_t now_us)
{
    const fc_land_config_t *c = &l->cfg;
    float u[3];
    up_body(l->q_hat, u);
    l->active = 1;
    l->fs_t0_us = fc->failsafe_t0_us;
    l->t_ctrl_us = now_us;
    l->v_z_mps = 0.0f;
    l->att_int[0] = l->att_int[1] = l->att_int[2] = 0.0f;
    l->landed_pending = 0;
    /* the velocity integrator carries the present thrust (hover feed-forward) */
    float a0 = commanded_thrust(c, fc->rotor_cmd_rad_s) * u[2] / c->mass_kg - c->gravity_mps2;
    l->v_int = c->vel_int_gain_per_s2 > 0.0f ? a0 / c->vel_int_gain_per_s2 : 0.0f;
    l->a_ff = c->vel_int_gain_per_s2 > 0.0f ? 0.0f : a0;
}

int fc_land_control(void *ctx, const fc_t *fc, uint64_t now_us, float w[4])
{
    fc_land_t *l = (fc_land_t *)ctx;
    const fc_land_config_t *c = &l->cfg;
    float dt = 0.002f; /* the first step: one sensor frame */
    if (!l->active || l->fs_t0_us != fc->failsafe_t0_us) start_landing(l, fc, now_us);
    else if (now_us > l->t_ctrl_us) dt = clampf((float)(now_us - l->t_ctrl_us) * 1e-6f, 1e-4f, 0.02f);
    l->t_ctrl_us = now_us;
    const float *q = l->q_hat;
    float omega[3];
    for (int k = 0; k < 3; k++) omega[k] = l->gyro_last_rad_s[k] - l->gyro_bias_rad_s[k];
    /* vertical velocity PI */
    float e = -c->descent_speed_mps - l->v_z_mps;
    l->v_int += e * dt;
    float a_cmd = c->vel_gain_per_s * e + c->vel_int_gain_per_s2 * l->v_int + l->a_ff;
    float u[3];
    up_body(q, u);
    float cz = u[2] > 0.7f ? u[2] : 0.7f;
    float thrust = c->mass_kg * (c->gravity_mps2 + a_cmd) / cz;
    if (thrust < 0.0f) thrust = 0.0f;
    /* level attitude, yaw rate 0: e_z x (R^T e_z) turns body z towards world z */
    float wn = c->att_bandwidth_rad_s, kp = wn * wn, kd = 1.6f * wn;
    float e_att[3] = {-u[1], u[0], 0.0f}, tau[3], tg[3];
    fc_land_arm_gravity_torque(c, q, l->eta_rad, tg);
    for (int k = 0; k < 3; k++) {
        l->att_int[k] += e_att[k] * dt;
        tau[k] = c->inertia_diag_kgm2[k] * (kp * e_att[k] + 0.25f * wn * kp * l->att_int[k] - kd * omega[k]) + tg[k];
    }
    float v[4] = {tau[0], tau[1], tau[2], thrust};
    for (int i = 0; i < 4; i++) {
        float w2 = 0.0f;
        for (int j = 0; j < 4; j++) w2 += c->mixer_inv[i][j] * v[j];
        w[i] = clampf(sqrtf(w2 > 0.0f ? w2 : 0.0f), c->rotor_speed_min_rad_s, c->rotor_speed_max_rad_s);
    }
    /* land detector */
    float weight = c->mass_kg * c->gravity_mps2;
    if (commanded_thrust(c, w) < c->detect_thrust_fraction * weight && l->v_z_mps > -0.5f * c->descent_speed_mps) {
        if (!l->landed_pending) {
            l->landed_pending = 1;
            l->landed_since_us = now_us;
        } else if (now_us - l->landed_since_us >= c->detect_time_us) {
            return 1;
        }
    } else {
        l->landed_pending = 0;
    }
    return 0;
}
