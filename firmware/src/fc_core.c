/* fc_core: see fc_core.h for the rules. Plain C99, no allocation, no OS calls. */
#include "fc_core.h"

#include <math.h>
#include <string.h>

#define HALF_WRAP 0x80000000u
#define DECIRAD_PER_RAD 10.0f
#define ROTOR_SPEED_INVALID 65535u

void fc_config_default(fc_config_t *c)
{
    memset(c, 0, sizeof(*c));
    c->system_id = 1;
    c->component_id = 1;
    c->mav_type = MAV_TYPE_QUADROTOR;
    c->autopilot = MAV_AUTOPILOT_GENERIC;
    c->command_timeout_us = 50000u;
    c->failsafe_action = FC_FAILSAFE_LAND;
    c->land_max_duration_us = 20000000u;
    c->telemetry_stale_us = 50000u;
    c->heartbeat_period_us = 1000000u;
    c->rotor_speed_min_rad_s = 0.0f;
    c->rotor_speed_max_rad_s = 2000.0f;
    c->joint_min_rad[0] = -1.8325957f;
    c->joint_max_rad[0] = 1.8325957f;
    c->joint_min_rad[1] = -3.1415927f;
    c->joint_max_rad[1] = 3.1415927f;
    for (int i = 0; i < 4; i++) c->thrust_per_w2_n[i] = 2.5e-6f;
    c->weight_n = 0.975f * 9.81f;
    c->disarm_max_thrust_fraction = 0.5f;
    c->gyro_range_rad_s = 34.906585f;
    c->accel_range_mps2 = 156.9064f;
}

void fc_init(fc_t *fc, const fc_config_t *cfg, fc_write_fn write, void *write_ctx)
{
    memset(fc, 0, sizeof(*fc));
    fc->cfg = *cfg;
    fc->write = write;
    fc->write_ctx = write_ctx;
    /* the first fc_step sends a heartbeat (next_heartbeat_us = 0) */
}

void fc_set_land_controller(fc_t *fc, fc_land_fn land, void *ctx)
{
    fc->land = land;
    fc->land_ctx = ctx;
}

static bool accept_unsigned(const mavlink_status_t *status, uint32_t msgid)
{
    (void)status;
    return msgid == MAVLINK_MSG_ID_HEARTBEAT || msgid == MAVLINK_MSG_ID_RADIO_STATUS;
}

void fc_enable_signing(fc_t *fc, const uint8_t key[32], uint8_t link_id, uint64_t timestamp)
{
    memset(&fc->signing, 0, sizeof(fc->signing));
    memset(&fc->signing_streams, 0, sizeof(fc->signing_streams));
    memcpy(fc->signing.secret_key, key, 32);
    fc->signing.link_id = link_id;
    fc->signing.timestamp = timestamp;
    fc->signing.flags = MAVLINK_SIGNING_FLAG_SIGN_OUTGOING;
    fc->signing.accept_unsigned_callback = accept_unsigned;
    fc->rx_status.signing = &fc->signing;
    fc->rx_status.signing_streams = &fc->signing_streams;
    fc->tx_status.signing = &fc->signing;
    fc->tx_status.signing_streams = &fc->signing_streams;
}

/* ---------------------------------------------------------------------------------------- */
/* output                                                                                    */
/* ---------------------------------------------------------------------------------------- */
static void emit(fc_t *fc)
{
    uint16_t n = mavlink_msg_to_send_buffer(fc->tx_frame, &fc->tx_msg);
    fc->stats.frames_sent++;
    if (fc->write) fc->write(fc->write_ctx, fc->tx_frame, n);
}

void fc_send_statustext(fc_t *fc, uint8_t severity, const char *text)
{
    char buf[MAVLINK_MSG_STATUSTEXT_FIELD_TEXT_LEN];
    size_t n = strlen(text);
    if (n > sizeof(buf)) n = sizeof(buf);
    memset(buf, 0, sizeof(buf));
    memcpy(buf, text, n);
    mavlink_msg_statustext_pack_status(fc->cfg.system_id, fc->cfg.component_id, &fc->tx_status,
                                       &fc->tx_msg, severity, buf, 0, 0);
    emit(fc);
}

void fc_heartbeat_status(const fc_t *fc, uint8_t *base_mode, uint32_t *custom_mode, uint8_t *system_status)
{
    uint8_t base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if (fc->armed) base |= MAV_MODE_FLAG_SAFETY_ARMED;
    *base_mode = base;
    if (fc->failsafe) {
        *custom_mode = FC_MODE_FAILSAFE_LAND;
        *system_status = MAV_STATE_CRITICAL;
    } else {
        *custom_mode = FC_MODE_OFFBOARD;
        *system_status = fc->armed ? MAV_STATE_ACTIVE : MAV_STATE_STANDBY;
    }
}

void fc_send_heartbeat(fc_t *fc)
{
    uint8_t base, status;
    uint32_t custom;
    fc_heartbeat_status(fc, &base, &custom, &status);
    mavlink_msg_heartbeat_pack_status(fc->cfg.system_id, fc->cfg.component_id, &fc->tx_status, &fc->tx_msg,
                                      fc->cfg.mav_type, fc->cfg.autopilot, base, custom, status);
    emit(fc);
    fc->status_sent = fc->status_version;
}

static float clipf(float x, float lo, float hi)
{
    return x < lo ? lo : (x > hi ? hi : x);
}

void fc_send_sensor(fc_t *fc, const fc_sensors_t *s)
{
    const fc_config_t *c = &fc->cfg;
    uint8_t flags = 0;
    float g[3], a[3], eta[2] = {0.0f, 0.0f};
    uint16_t w[4];
    if (fc->armed) flags |= DSAM_SENSOR_FLAGS_ARMED;
    if (fc->failsafe) flags |= DSAM_SENSOR_FLAGS_CMD_TIMEOUT;
    for (int i = 0; i < 3; i++) {
        g[i] = s->gyro_rad_s[i];
        a[i] = s->specific_force_mps2[i];
        if (!(fabsf(g[i]) <= c->gyro_range_rad_s)) { /* NaN counts as saturated */
            flags |= DSAM_SENSOR_FLAGS_GYRO_SATURATED;
            g[i] = g[i] > 0.0f ? c->gyro_range_rad_s : -c->gyro_range_rad_s;
        }
        if (!(fabsf(a[i]) <= c->accel_range_mps2)) {
            flags |= DSAM_SENSOR_FLAGS_ACCEL_SATURATED;
            a[i] = a[i] > 0.0f ? c->accel_range_mps2 : -c->accel_range_mps2;
        }
    }
    if (!s->rotor_valid || fc->now_us - s->rotor_time_us > c->telemetry_stale_us)
        flags |= DSAM_SENSOR_FLAGS_ROTOR_STALE;
    for (int i = 0; i < 4; i++) {
        if (!s->rotor_valid) {
            w[i] = ROTOR_SPEED_INVALID;
        } else {
            float d = s->rotor_speed_rad_s[i] * DECIRAD_PER_RAD;
            d = (d == d) ? clipf(d, 0.0f, 65534.0f) : 0.0f;
            w[i] = (uint16_t)lroundf(d);
        }
    }
    if (!s->joint_valid || fc->now_us - s->joint_time_us > c->telemetry_stale_us)
        flags |= DSAM_SENSOR_FLAGS_JOINT_STALE;
    if (s->joint_valid) {
        eta[0] = s->joint_angle_rad[0];
        eta[1] = s->joint_angle_rad[1];
    }
    mavlink_msg_dsam_sensor_pack_status(c->system_id, c->component_id, &fc->tx_status, &fc->tx_msg,
                                        (uint32_t)s->imu_time_us, g, a, w, eta, flags);
    emit(fc);
}

/* "prefix<n>suffix" into dst (n >= 0 as decimal), no stdio. */
static void text_num(char *dst, size_t cap, const char *prefix, long n, const char *suffix)
{
    char digits[24];
    size_t k = 0, len = 0;
    unsigned long u = n < 0 ? 0ul : (unsigned long)n;
    do {
        digits[k++] = (char)('0' + (int)(u % 10ul));
        u /= 10ul;
    } while (u && k < sizeof(digits));
    for (const char *p = prefix; *p && len + 1 < cap; p++) dst[len++] = *p;
    while (k && len + 1 < cap) dst[len++] = digits[--k];
    for (const char *p = suffix; *p && len + 1 < cap; p++) dst[len++] = *p;
    dst[len] = '\0';
}

/* ---------------------------------------------------------------------------------------- */
/* arming                                                                                    */
/* ---------------------------------------------------------------------------------------- */
float fc_commanded_thrust_n(const fc_t *fc)
{
    float t = 0.0f;
    for (int i = 0; i < 4; i++) t += fc->cfg.thrust_per_w2_n[i] * fc->rotor_cmd_rad_s[i] * fc->rotor_cmd_rad_s[i];
    return t;
}

static void motors_zero(fc_t *fc)
{
    for (int i = 0; i < 4; i++) fc->rotor_cmd_rad_s[i] = 0.0f;
}

static void do_arm(fc_t *fc)
{
    if (fc->failsafe) {
        fc_send_statustext(fc, MAV_SEVERITY_WARNING, "Arm refused: failsafe active until disarmed");
        return;
    }
    if (fc->armed) return;
    fc->armed = 1;
    motors_zero(fc);
    fc->t_fresh_us = fc->now_us;
    fc->ignored_reported = 0;
    fc->stats.arms++;
    fc->status_version++;
    fc_send_statustext(fc, MAV_SEVERITY_INFO, "Armed");
}

static void do_disarm(fc_t *fc, const char *reason, uint8_t severity)
{
    if (!fc->armed && !fc->failsafe) return;
    fc->armed = 0;
    fc->failsafe = 0;
    motors_zero(fc);
    fc->ignored_reported = 0;
    fc->stats.disarms++;
    fc->status_version++;
    fc_send_statustext(fc, severity, reason);
}

/* ---------------------------------------------------------------------------------------- */
/* incoming                                                                                  */
/* ---------------------------------------------------------------------------------------- */
static int for_us(const fc_t *fc, uint8_t ts, uint8_t tc)
{
    return (ts == 0 || ts == fc->cfg.system_id) && (tc == 0 || tc == fc->cfg.component_id);
}

int fc_command_fresh(const fc_t *fc, uint64_t now_us, uint32_t sample_time_us)
{
    uint32_t age = (uint32_t)now_us - sample_time_us; /* modulo 2^32 */
    return age < HALF_WRAP && age <= fc->cfg.command_timeout_us;
}

static void on_rotor_cmd(fc_t *fc, const mavlink_message_t *msg)
{
    mavlink_dsam_rotor_speed_cmd_t m;
    mavlink_msg_dsam_rotor_speed_cmd_decode(msg, &m);
    if (!for_us(fc, m.target_system, m.target_component)) {
        fc->stats.wrong_target++;
        return;
    }
    if (!fc->armed || fc->failsafe) {
        fc->stats.rotor_cmds_ignored++;
        if (!fc->ignored_reported) {
            fc->ignored_reported = 1;
            fc_send_statustext(fc, MAV_SEVERITY_NOTICE,
                               fc->failsafe ? "Rotor commands ignored: failsafe" : "Rotor commands ignored: disarmed");
        }
        return;
    }
    if (!fc_command_fresh(fc, fc->now_us, m.sample_time_us)) {
        fc->stats.rotor_cmds_stale++;
        return;
    }
    int clipped = 0;
    for (int i = 0; i < 4; i++) {
        float x = (float)m.rotor_speed_cmd_decirad_s[i] / DECIRAD_PER_RAD;
        if (x < fc->cfg.rotor_speed_min_rad_s || x > fc->cfg.rotor_speed_max_rad_s) {
            clipped = 1;
            x = clipf(x, fc->cfg.rotor_speed_min_rad_s, fc->cfg.rotor_speed_max_rad_s);
        }
        fc->rotor_cmd_rad_s[i] = x;
    }
    if (clipped) fc->stats.rotor_cmds_clipped++;
    fc->t_fresh_us = fc->now_us;
    fc->stats.rotor_cmds_applied++;
}

static void on_joint_cmd(fc_t *fc, const mavlink_message_t *msg)
{
    mavlink_dsam_joint_position_cmd_t m;
    mavlink_msg_dsam_joint_position_cmd_decode(msg, &m);
    if (!for_us(fc, m.target_system, m.target_component)) {
        fc->stats.wrong_target++;
        return;
    }
    if (!fc->armed || fc->failsafe) {
        fc->stats.joint_cmds_ignored++;
        return;
    }
    if (!fc_command_fresh(fc, fc->now_us, m.sample_time_us)) {
        fc->stats.joint_cmds_stale++;
        return;
    }
    if (!isfinite(m.joint_pos_cmd_rad[0]) || !isfinite(m.joint_pos_cmd_rad[1])) {
        fc->stats.joint_cmds_nonfinite++;
        fc_send_statustext(fc, MAV_SEVERITY_WARNING, "Joint command with NaN/Inf dropped");
        return;
    }
    for (int j = 0; j < 2; j++)
        fc->joint_goal_rad[j] = clipf(m.joint_pos_cmd_rad[j], fc->cfg.joint_min_rad[j], fc->cfg.joint_max_rad[j]);
    fc->joint_goal_valid = 1;
    fc->joint_goal_new = 1;
    fc->stats.joint_cmds_applied++;
}

static void send_ack(fc_t *fc, const mavlink_message_t *msg, uint16_t command, uint8_t result)
{
    mavlink_msg_command_ack_pack_status(fc->cfg.system_id, fc->cfg.component_id, &fc->tx_status, &fc->tx_msg,
                                        command, result, 0, 0, msg->sysid, msg->compid);
    emit(fc);
}

static void on_command_long(fc_t *fc, const mavlink_message_t *msg)
{
    mavlink_command_long_t m;
    mavlink_msg_command_long_decode(msg, &m);
    if (!for_us(fc, m.target_system, m.target_component)) {
        fc->stats.wrong_target++;
        return;
    }
    fc->stats.commands_long++;
    if (m.command != MAV_CMD_COMPONENT_ARM_DISARM) {
        send_ack(fc, msg, m.command, MAV_RESULT_UNSUPPORTED);
        return;
    }
    if (!isfinite(m.param1) || !isfinite(m.param2)) {
        send_ack(fc, msg, m.command, MAV_RESULT_DENIED);
        return;
    }
    if (m.param1 >= 0.5f) {
        send_ack(fc, msg, m.command, fc->failsafe ? MAV_RESULT_TEMPORARILY_REJECTED : MAV_RESULT_ACCEPTED);
        do_arm(fc);
        return;
    }
    int forced = lroundf(m.param2) == FC_FORCE_DISARM_MAGIC;
    float thrust = fc_commanded_thrust_n(fc);
    if (!forced && fc->armed && thrust > fc->cfg.disarm_max_thrust_fraction * fc->cfg.weight_n) {
        char text[MAVLINK_MSG_STATUSTEXT_FIELD_TEXT_LEN + 1];
        fc->stats.disarms_refused++;
        send_ack(fc, msg, m.command, MAV_RESULT_DENIED);
        text_num(text, sizeof(text), "Disarm refused: flying (", lroundf(100.0f * thrust / fc->cfg.weight_n),
                 "% thrust)");
        fc_send_statustext(fc, MAV_SEVERITY_WARNING, text);
        return;
    }
    send_ack(fc, msg, m.command, MAV_RESULT_ACCEPTED);
    if (forced)
        do_disarm(fc, "Disarmed (forced)", MAV_SEVERITY_WARNING);
    else
        do_disarm(fc, "Disarmed", MAV_SEVERITY_INFO);
}

static void on_timesync(fc_t *fc, const mavlink_message_t *msg)
{
    mavlink_timesync_t m;
    mavlink_msg_timesync_decode(msg, &m);
    if (m.tc1 != 0) return; /* a response: we send no requests */
    int64_t now_ns = (int64_t)(fc->now_us * 1000u);
    mavlink_msg_timesync_pack_status(fc->cfg.system_id, fc->cfg.component_id, &fc->tx_status, &fc->tx_msg,
                                     now_ns > 0 ? now_ns : 1, m.ts1);
    emit(fc);
    fc->stats.timesync_answered++;
}

void fc_handle_message(fc_t *fc, uint64_t now_us, const mavlink_message_t *msg)
{
    fc->now_us = now_us;
    switch (msg->msgid) {
    case MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD: on_rotor_cmd(fc, msg); break;
    case MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD: on_joint_cmd(fc, msg); break;
    case MAVLINK_MSG_ID_COMMAND_LONG: on_command_long(fc, msg); break;
    case MAVLINK_MSG_ID_TIMESYNC: on_timesync(fc, msg); break;
    default: break;
    }
    if (fc->status_version != fc->status_sent) fc_send_heartbeat(fc);
}

int fc_handle_frame(fc_t *fc, uint64_t now_us, const uint8_t *data, size_t len)
{
    int accepted = 0;
    for (size_t i = 0; i < len; i++) {
        mavlink_status_t st;
        uint8_t r = mavlink_frame_char_buffer(&fc->rx_buf, &fc->rx_status, data[i], &fc->rx_msg, &st);
        if (r == MAVLINK_FRAMING_OK) {
            if (fc->rx_msg.magic != MAVLINK_STX) { /* MAVLink 1: we speak MAVLink 2 only */
                fc->stats.mavlink1_ignored++;
                continue;
            }
            fc->stats.frames_ok++;
            accepted++;
            if (fc->tap) fc->tap(fc->tap_ctx, &fc->rx_msg);
            fc_handle_message(fc, now_us, &fc->rx_msg);
        } else if (r == MAVLINK_FRAMING_BAD_CRC) {
            fc->stats.bad_crc++;
        } else if (r == MAVLINK_FRAMING_BAD_SIGNATURE) {
            fc->stats.bad_signature++;
        }
    }
    return accepted;
}

/* ---------------------------------------------------------------------------------------- */
/* time                                                                                      */
/* ---------------------------------------------------------------------------------------- */
static void enter_failsafe(fc_t *fc)
{
    char text[MAVLINK_MSG_STATUSTEXT_FIELD_TEXT_LEN + 1];
    long age_ms = (long)((fc->now_us - fc->t_fresh_us + 500u) / 1000u);
    fc->stats.failsafes++;
    if (fc->cfg.failsafe_action == FC_FAILSAFE_STOP || fc->land == NULL) {
        fc->stats.failsafe_cuts++;
        text_num(text, sizeof(text), "FC failsafe: no command ", age_ms, " ms, motors stop");
        do_disarm(fc, text, MAV_SEVERITY_CRITICAL);
        return;
    }
    fc->failsafe = 1;
    fc->failsafe_t0_us = fc->now_us;
    fc->status_version++;
    text_num(text, sizeof(text), "FC failsafe: no command ", age_ms, " ms, landing");
    fc_send_statustext(fc, MAV_SEVERITY_CRITICAL, text);
}

static void failsafe_control(fc_t *fc)
{
    if (fc->now_us - fc->failsafe_t0_us > fc->cfg.land_max_duration_us) {
        char text[MAVLINK_MSG_STATUSTEXT_FIELD_TEXT_LEN + 1];
        fc->stats.failsafe_cuts++;
        text_num(text, sizeof(text), "FC failsafe: landing took > ",
                 (long)(fc->cfg.land_max_duration_us / 1000000u), " s, motors stop");
        do_disarm(fc, text, MAV_SEVERITY_CRITICAL);
        return;
    }
    float w[4];
    for (int i = 0; i < 4; i++) w[i] = fc->rotor_cmd_rad_s[i];
    int landed = fc->land(fc->land_ctx, fc, fc->now_us, w);
    for (int i = 0; i < 4; i++)
        fc->rotor_cmd_rad_s[i] = isfinite(w[i]) ? clipf(w[i], fc->cfg.rotor_speed_min_rad_s, fc->cfg.rotor_speed_max_rad_s)
                                                : 0.0f;
    if (landed) {
        fc->stats.failsafe_landings++;
        do_disarm(fc, "FC failsafe: landed, disarmed", MAV_SEVERITY_CRITICAL);
    }
}

void fc_step(fc_t *fc, uint64_t now_us, const fc_sensors_t *sensors)
{
    fc->now_us = now_us;
    if (fc->armed && !fc->failsafe && now_us - fc->t_fresh_us >= fc->cfg.command_timeout_us) enter_failsafe(fc);
    if (fc->failsafe) failsafe_control(fc);
    if (fc->status_version != fc->status_sent || now_us >= fc->next_heartbeat_us) {
        fc_send_heartbeat(fc);
        fc->next_heartbeat_us = now_us + fc->cfg.heartbeat_period_us;
    }
    if (sensors) fc_send_sensor(fc, sensors);
}
