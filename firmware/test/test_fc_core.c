/* Unit tests of fc_core: the emulator's failsafe, age-check and arming cases (tests/sitl), on
 * frames encoded by a companion-side MAVLink encoder and decoded back from the core's output. */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "fc_core.h"

static int g_fail = 0, g_checks = 0;
#define CHECK(c)                                                                 \
    do {                                                                         \
        g_checks++;                                                              \
        if (!(c)) {                                                              \
            g_fail++;                                                            \
            fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #c); \
        }                                                                        \
    } while (0)

/* -- what the FC sent, decoded by a separate parser ------------------------------------- */
#define MAXOUT 256
typedef struct {
    mavlink_message_t msgs[MAXOUT];
    int n;
    mavlink_message_t buf;
    mavlink_status_t st;
} capture_t;

static void capture_write(void *ctx, const uint8_t *frame, size_t len)
{
    capture_t *c = (capture_t *)ctx;
    for (size_t i = 0; i < len; i++) {
        mavlink_status_t s;
        mavlink_message_t m;
        if (mavlink_frame_char_buffer(&c->buf, &c->st, frame[i], &m, &s) == MAVLINK_FRAMING_OK && c->n < MAXOUT)
            c->msgs[c->n++] = m;
    }
}

static int count(const capture_t *c, uint32_t msgid)
{
    int k = 0;
    for (int i = 0; i < c->n; i++) k += c->msgs[i].msgid == msgid;
    return k;
}

/* the last STATUSTEXT's text (or "") */
static const char *last_text(const capture_t *c, char out[51], uint8_t *severity)
{
    out[0] = '\0';
    for (int i = c->n - 1; i >= 0; i--) {
        if (c->msgs[i].msgid != MAVLINK_MSG_ID_STATUSTEXT) continue;
        mavlink_statustext_t t;
        mavlink_msg_statustext_decode(&c->msgs[i], &t);
        memcpy(out, t.text, 50);
        out[50] = '\0';
        if (severity) *severity = t.severity;
        break;
    }
    return out;
}

static int last_ack(const capture_t *c, mavlink_command_ack_t *a)
{
    for (int i = c->n - 1; i >= 0; i--) {
        if (c->msgs[i].msgid == MAVLINK_MSG_ID_COMMAND_ACK) {
            mavlink_msg_command_ack_decode(&c->msgs[i], a);
            return 1;
        }
    }
    return 0;
}

/* -- the companion's side --------------------------------------------------------------- */
static mavlink_status_t g_gcs;
static mavlink_message_t g_msg;
static uint8_t g_frame[MAVLINK_MAX_PACKET_LEN];

static void deliver(fc_t *fc, uint64_t now_us)
{
    uint16_t n = mavlink_msg_to_send_buffer(g_frame, &g_msg);
    fc_handle_frame(fc, now_us, g_frame, n);
}

static void send_rotor(fc_t *fc, uint64_t now_us, uint32_t st, uint16_t d0, uint16_t d1, uint16_t d2, uint16_t d3)
{
    uint16_t d[4] = {d0, d1, d2, d3};
    mavlink_msg_dsam_rotor_speed_cmd_pack_status(1, 191, &g_gcs, &g_msg, 1, 1, st, d);
    deliver(fc, now_us);
}

static void send_joint(fc_t *fc, uint64_t now_us, uint32_t st, float e0, float e1)
{
    float e[2] = {e0, e1};
    mavlink_msg_dsam_joint_position_cmd_pack_status(1, 191, &g_gcs, &g_msg, 1, 1, st, e);
    deliver(fc, now_us);
}

static void send_command(fc_t *fc, uint64_t now_us, uint8_t ts, uint16_t cmd, float p1, float p2)
{
    mavlink_msg_command_long_pack_status(1, 191, &g_gcs, &g_msg, ts, 1, cmd, 0, p1, p2, 0, 0, 0, 0, 0);
    deliver(fc, now_us);
}

static void arm(fc_t *fc, uint64_t now_us, int on, float p2)
{
    send_command(fc, now_us, 1, MAV_CMD_COMPONENT_ARM_DISARM, on ? 1.0f : 0.0f, p2);
}

static fc_sensors_t rest(uint64_t t_us)
{
    fc_sensors_t s;
    memset(&s, 0, sizeof(s));
    s.imu_time_us = t_us;
    s.specific_force_mps2[2] = 9.81f;
    s.rotor_valid = s.joint_valid = 1;
    s.rotor_time_us = s.joint_time_us = t_us;
    return s;
}

static uint8_t last_sensor_flags(const capture_t *c)
{
    for (int i = c->n - 1; i >= 0; i--)
        if (c->msgs[i].msgid == MAVLINK_MSG_ID_DSAM_SENSOR) return mavlink_msg_dsam_sensor_get_status_flags(&c->msgs[i]);
    return 0xFF;
}

static void setup(fc_t *fc, capture_t *c, fc_failsafe_action_t action)
{
    fc_config_t cfg;
    fc_config_default(&cfg);
    cfg.failsafe_action = action;
    memset(c, 0, sizeof(*c));
    memset(&g_gcs, 0, sizeof(g_gcs));
    fc_init(fc, &cfg, capture_write, c);
}

/* a landing controller that holds 900 rad/s and reports landed when told */
static int g_landed;
static int hold_land(void *ctx, const fc_t *fc, uint64_t now_us, float w[4])
{
    (void)ctx; (void)fc; (void)now_us;
    for (int i = 0; i < 4; i++) w[i] = 900.0f;
    return g_landed;
}

static fc_t fc; /* large: static */
static capture_t cap;

static void test_arm_disarm_acked_and_reported(void)
{
    char text[51];
    mavlink_command_ack_t a;
    uint8_t base, status;
    uint32_t custom;
    setup(&fc, &cap, FC_FAILSAFE_LAND);
    fc_heartbeat_status(&fc, &base, &custom, &status);
    CHECK(base == MAV_MODE_FLAG_CUSTOM_MODE_ENABLED && custom == 0 && status == MAV_STATE_STANDBY);
    arm(&fc, 1000, 1, 0);
    CHECK(last_ack(&cap, &a) && a.command == MAV_CMD_COMPONENT_ARM_DISARM && a.result == MAV_RESULT_ACCEPTED);
    CHECK(a.target_system == 1 && a.target_component == 191); /* the ACK goes back to the sender */
    CHECK(!strcmp(last_text(&cap, text, NULL), "Armed") && fc.armed);
    fc_heartbeat_status(&fc, &base, &custom, &status);
    CHECK((base & MAV_MODE_FLAG_SAFETY_ARMED) && status == MAV_STATE_ACTIVE);
    CHECK(count(&cap, MAVLINK_MSG_ID_HEARTBEAT) == 1); /* at once on the change */
    arm(&fc, 2000, 0, 0);
    CHECK(last_ack(&cap, &a) && a.result == MAV_RESULT_ACCEPTED);
    CHECK(!strcmp(last_text(&cap, text, NULL), "Disarmed") && !fc.armed);
    for (int i = 0; i < 4; i++) CHECK(fc.rotor_cmd_rad_s[i] == 0.0f);
    send_command(&fc, 3000, 1, 520, 0, 0);
    CHECK(last_ack(&cap, &a) && a.command == 520 && a.result == MAV_RESULT_UNSUPPORTED);
    int n = cap.n;
    send_command(&fc, 3000, 7, MAV_CMD_COMPONENT_ARM_DISARM, 1, 0);
    CHECK(cap.n == n && !fc.armed && fc.stats.wrong_target == 1);
    send_command(&fc, 3000, 1, MAV_CMD_COMPONENT_ARM_DISARM, NAN, 0);
    CHECK(last_ack(&cap, &a) && a.result == MAV_RESULT_DENIED && !fc.armed);
}

static void test_disarm_in_flight_refused_unless_forced(void)
{
    char text[51];
    mavlink_command_ack_t a;
    setup(&fc, &cap, FC_FAILSAFE_LAND);
    arm(&fc, 0, 1, 0);
    send_rotor(&fc, 1000, 1000, 9800, 9800, 9800, 9800); /* 980 rad/s: 9.60 N of 9.56 N weight */
    arm(&fc, 1500, 0, 0);
    CHECK(last_ack(&cap, &a) && a.result == MAV_RESULT_DENIED && fc.armed);
    CHECK(!strncmp(last_text(&cap, text, NULL), "Disarm refused: flying (", 24));
    CHECK(!strcmp(text, "Disarm refused: flying (100% thrust)"));
    arm(&fc, 1600, 0, FC_FORCE_DISARM_MAGIC);
    CHECK(last_ack(&cap, &a) && a.result == MAV_RESULT_ACCEPTED && !fc.armed);
    CHECK(!strcmp(last_text(&cap, text, NULL), "Disarmed (forced)"));
    for (int i = 0; i < 4; i++) CHECK(fc.rotor_cmd_rad_s[i] == 0.0f);
}

static void test_commands_ignored_while_disarmed_reported_once(void)
{
    char text[51];
    int sensors = 0;
    setup(&fc, &cap, FC_FAILSAFE_LAND);
    send_rotor(&fc, 0, 0, 15000, 15000, 15000, 15000);
    CHECK(!strcmp(last_text(&cap, text, NULL), "Rotor commands ignored: disarmed"));
    fc.stats.rotor_cmds_ignored = 0;
    cap.n = 0;
    for (int k = 0; k < 300; k++) {
        uint64_t t = 2000u * (uint64_t)k;
        send_rotor(&fc, t, (uint32_t)t, 15000, 15000, 15000, 15000);
        send_joint(&fc, t, (uint32_t)t, 0.5f, 0.3f);
        fc_sensors_t s = rest(t);
        fc_step(&fc, t, &s);
        if (cap.n > MAXOUT - 8) {
            sensors += count(&cap, MAVLINK_MSG_ID_DSAM_SENSOR);
            CHECK(count(&cap, MAVLINK_MSG_ID_STATUSTEXT) == 0); /* reported once, not 300 times */
            cap.n = 0;
        }
    }
    sensors += count(&cap, MAVLINK_MSG_ID_DSAM_SENSOR);
    CHECK(count(&cap, MAVLINK_MSG_ID_STATUSTEXT) == 0);
    CHECK(fc.stats.rotor_cmds_ignored == 300 && fc.stats.rotor_cmds_applied == 0);
    CHECK(fc.stats.joint_cmds_ignored == 300 && !fc.joint_goal_valid);
    CHECK(fc.stats.frames_sent == 300 + 1 + 1); /* sensors, one STATUSTEXT, one heartbeat (1 Hz) */
    for (int i = 0; i < 4; i++) CHECK(fc.rotor_cmd_rad_s[i] == 0.0f);
    CHECK(sensors == 300);
}

static void test_rotor_commands_clipped_and_stale_dropped(void)
{
    setup(&fc, &cap, FC_FAILSAFE_LAND);
    uint64_t now = 10000;
    arm(&fc, now, 1, 0);
    send_rotor(&fc, now, (uint32_t)now, 30000, 1000, 0, 65534);
    CHECK(fc.rotor_cmd_rad_s[0] == 2000.0f && fc.rotor_cmd_rad_s[1] == 100.0f && fc.rotor_cmd_rad_s[2] == 0.0f &&
          fc.rotor_cmd_rad_s[3] == 2000.0f);
    CHECK(fc.stats.rotor_cmds_clipped == 1);
    send_rotor(&fc, now, (uint32_t)(now + 2000), 2000, 2000, 2000, 2000);  /* from the FC's future */
    send_rotor(&fc, 70000, (uint32_t)(70000 - 60000 - 1), 2000, 2000, 2000, 2000); /* 60 ms old */
    CHECK(fc.stats.rotor_cmds_stale == 2 && fc.rotor_cmd_rad_s[1] == 100.0f);
}

static void test_joint_commands_guarded_and_clipped(void)
{
    char text[51];
    setup(&fc, &cap, FC_FAILSAFE_LAND);
    arm(&fc, 0, 1, 0);
    send_joint(&fc, 0, 0, NAN, 0.1f);
    CHECK(!strcmp(last_text(&cap, text, NULL), "Joint command with NaN/Inf dropped"));
    CHECK(fc.stats.joint_cmds_nonfinite == 1 && !fc.joint_goal_valid);
    send_joint(&fc, 0, 0, 5.0f, -0.2f);
    CHECK(fc.joint_goal_valid && fc.joint_goal_new && fc.joint_goal_rad[0] == fc.cfg.joint_max_rad[0] &&
          fc.joint_goal_rad[1] == -0.2f);
}

static void test_stale_joint_commands_dropped_like_rotor_commands(void)
{
    setup(&fc, &cap, FC_FAILSAFE_LAND);
    uint64_t now = 200000;
    uint32_t to = fc.cfg.command_timeout_us;
    arm(&fc, now, 1, 0);
    send_joint(&fc, now, (uint32_t)(now + 2000), 0.4f, 0.2f);
    send_joint(&fc, now, (uint32_t)(now - to - 1), 0.4f, 0.2f);
    send_joint(&fc, now, (uint32_t)(now - 0x80000000u), 0.4f, 0.2f);
    CHECK(fc.stats.joint_cmds_stale == 3 && fc.stats.joint_cmds_applied == 0 && !fc.joint_goal_valid);
    send_joint(&fc, now, (uint32_t)(now - to), 0.3f, 0.1f); /* exactly the timeout old */
    CHECK(fc.joint_goal_valid && fc.joint_goal_rad[0] == 0.3f);
    send_joint(&fc, now, (uint32_t)now, 0.2f, 0.1f);
    CHECK(fc.joint_goal_rad[0] == 0.2f && fc.stats.joint_cmds_applied == 2 && fc.stats.joint_cmds_stale == 3);
}

static void test_age_check_across_the_uint32_wrap(void)
{
    setup(&fc, &cap, FC_FAILSAFE_LAND);
    uint64_t now = (1ull << 32) + 1000u; /* the FC's sample clock reads 1000 */
    CHECK(fc_command_fresh(&fc, now, 1000u));
    CHECK(fc_command_fresh(&fc, now, (uint32_t)(1000u - 50000u))); /* 50 ms old, before the wrap */
    CHECK(!fc_command_fresh(&fc, now, (uint32_t)(1000u - 50001u)));
    CHECK(!fc_command_fresh(&fc, now, 1001u));
}

static void test_command_timeout_failsafe_flag_text_and_landing(void)
{
    char text[51];
    uint8_t sev = 0;
    setup(&fc, &cap, FC_FAILSAFE_LAND);
    fc_set_land_controller(&fc, hold_land, NULL);
    g_landed = 0;
    uint64_t t = 0, t_last = 0, t_flag = 0;
    arm(&fc, 100000, 1, 0);
    for (t = 100000; t <= 520000; t += 2000) {
        if (t < 300000) {
            send_rotor(&fc, t, (uint32_t)(t - 2000), 3000, 3000, 3000, 3000);
            t_last = t;
        }
        fc_sensors_t s = rest(t);
        fc_step(&fc, t, &s);
        if (!t_flag && (last_sensor_flags(&cap) & DSAM_SENSOR_FLAGS_CMD_TIMEOUT)) t_flag = t;
        if (t < t_last + 50000) CHECK(!fc.failsafe);
        if (t == 500000) g_landed = 1;
        if (cap.n > MAXOUT - 8) cap.n = 0; /* keep the newest */
    }
    CHECK(fc.stats.failsafes == 1 && fc.stats.failsafe_landings == 1);
    CHECK(t_flag == t_last + 50000); /* the first frame flagged comes 50 ms after the last command */
    CHECK(!fc.armed && !fc.failsafe);
    CHECK(!strcmp(last_text(&cap, text, &sev), "FC failsafe: landed, disarmed") && sev == MAV_SEVERITY_CRITICAL);
    for (int i = 0; i < 4; i++) CHECK(fc.rotor_cmd_rad_s[i] == 0.0f);
}

static void test_failsafe_text_names_the_age(void)
{
    char text[51];
    setup(&fc, &cap, FC_FAILSAFE_LAND);
    fc_set_land_controller(&fc, hold_land, NULL);
    g_landed = 0;
    arm(&fc, 0, 1, 0);
    for (uint64_t t = 0; t <= 60000; t += 2000) fc_step(&fc, t, NULL);
    CHECK(fc.failsafe && !strcmp(last_text(&cap, text, NULL), "FC failsafe: no command 50 ms, landing"));
}

static void test_failsafe_stop_cuts_the_motors_at_once(void)
{
    char text[51];
    setup(&fc, &cap, FC_FAILSAFE_STOP);
    arm(&fc, 0, 1, 0);
    send_rotor(&fc, 2000, 0, 4000, 4000, 4000, 4000);
    for (uint64_t t = 2000; t <= 60000; t += 2000) fc_step(&fc, t, NULL);
    CHECK(fc.stats.failsafe_cuts == 1 && !fc.armed && !fc.failsafe);
    CHECK(!strcmp(last_text(&cap, text, NULL), "FC failsafe: no command 50 ms, motors stop"));
    for (int i = 0; i < 4; i++) CHECK(fc.rotor_cmd_rad_s[i] == 0.0f);
}

static void test_failsafe_latches_commands_until_disarmed(void)
{
    mavlink_command_ack_t a;
    char text[51];
    uint8_t base, status;
    uint32_t custom;
    setup(&fc, &cap, FC_FAILSAFE_LAND);
    fc_set_land_controller(&fc, hold_land, NULL);
    g_landed = 0;
    arm(&fc, 0, 1, 0);
    for (uint64_t t = 0; t <= 60000; t += 2000) fc_step(&fc, t, NULL);
    CHECK(fc.failsafe);
    fc_heartbeat_status(&fc, &base, &custom, &status);
    CHECK(custom == FC_MODE_FAILSAFE_LAND && status == MAV_STATE_CRITICAL);
    send_rotor(&fc, 60000, 60000, 0, 0, 0, 0);
    CHECK(fc.stats.rotor_cmds_ignored == 1);
    CHECK(!strcmp(last_text(&cap, text, NULL), "Rotor commands ignored: failsafe"));
    send_joint(&fc, 60000, 60000, 0.1f, 0.1f);
    CHECK(fc.stats.joint_cmds_ignored == 1 && !fc.joint_goal_valid);
    arm(&fc, 60000, 1, 0);
    CHECK(last_ack(&cap, &a) && a.result == MAV_RESULT_TEMPORARILY_REJECTED);
    CHECK(!strcmp(last_text(&cap, text, NULL), "Arm refused: failsafe active until disarmed"));
    fc_step(&fc, 62000, NULL);
    for (int i = 0; i < 4; i++) CHECK(fc.rotor_cmd_rad_s[i] == 900.0f); /* the FC flies it */
    /* the landing is cut after land_max_duration */
    for (uint64_t t = 62000; t <= 62000 + fc.cfg.land_max_duration_us + 4000; t += 2000) {
        fc_step(&fc, t, NULL);
        if (cap.n > MAXOUT - 8) cap.n = 0;
    }
    CHECK(!fc.armed && !fc.failsafe && fc.stats.failsafe_cuts == 1);
    CHECK(!strcmp(last_text(&cap, text, NULL), "FC failsafe: landing took > 20 s, motors stop"));
    /* disarmed: arming works again */
    arm(&fc, 30000000, 1, 0);
    CHECK(last_ack(&cap, &a) && a.result == MAV_RESULT_ACCEPTED && fc.armed);
}

static void test_sensor_frame_fields_and_flags(void)
{
    setup(&fc, &cap, FC_FAILSAFE_LAND);
    fc_sensors_t s = rest(4002);
    s.gyro_rad_s[0] = 0.25f;
    s.gyro_rad_s[1] = -50.0f;
    s.specific_force_mps2[2] = 9.81f;
    s.rotor_speed_rad_s[0] = 123.44f;
    s.rotor_speed_rad_s[1] = 7000.0f;
    s.joint_angle_rad[1] = -0.5f;
    fc_step(&fc, 4002, &s);
    mavlink_dsam_sensor_t m;
    mavlink_msg_dsam_sensor_decode(&cap.msgs[cap.n - 1], &m);
    CHECK(cap.msgs[cap.n - 1].msgid == MAVLINK_MSG_ID_DSAM_SENSOR && m.sample_time_us == 4002);
    CHECK(m.gyro_body_rad_s[0] == 0.25f && m.gyro_body_rad_s[1] == -fc.cfg.gyro_range_rad_s);
    CHECK(m.status_flags == DSAM_SENSOR_FLAGS_GYRO_SATURATED);
    CHECK(m.rotor_speed_decirad_s[0] == 1234 && m.rotor_speed_decirad_s[1] == 65534);
    CHECK(m.joint_angle_rad[1] == -0.5f);
    s = rest(200000);
    s.rotor_valid = 0;
    s.joint_time_us = 200000 - 50001;
    fc_step(&fc, 200000, &s);
    mavlink_msg_dsam_sensor_decode(&cap.msgs[cap.n - 1], &m);
    CHECK(m.status_flags == (DSAM_SENSOR_FLAGS_ROTOR_STALE | DSAM_SENSOR_FLAGS_JOINT_STALE));
    CHECK(m.rotor_speed_decirad_s[0] == 65535);
}

static void test_signing(void)
{
    uint8_t key[32];
    for (int i = 0; i < 32; i++) key[i] = (uint8_t)(i * 7 + 1);
    setup(&fc, &cap, FC_FAILSAFE_LAND);
    fc_enable_signing(&fc, key, 0, 1000000);
    /* unsigned commands are refused */
    arm(&fc, 0, 1, 0);
    CHECK(!fc.armed && fc.stats.bad_signature == 1);
    /* signed ones pass; the FC's frames are signed */
    mavlink_signing_t gs;
    mavlink_signing_streams_t gss;
    memset(&gs, 0, sizeof(gs));
    memset(&gss, 0, sizeof(gss));
    memcpy(gs.secret_key, key, 32);
    gs.flags = MAVLINK_SIGNING_FLAG_SIGN_OUTGOING;
    gs.timestamp = 2000000;
    g_gcs.signing = &gs;
    g_gcs.signing_streams = &gss;
    cap.n = 0;
    arm(&fc, 0, 1, 0);
    CHECK(fc.armed);
    CHECK(cap.n >= 1 && (cap.msgs[0].incompat_flags & MAVLINK_IFLAG_SIGNED));
    /* a frame signed with another key is refused */
    gs.secret_key[0] ^= 1;
    arm(&fc, 0, 0, 0);
    CHECK(fc.armed && fc.stats.bad_signature == 2);
    g_gcs.signing = NULL;
    g_gcs.signing_streams = NULL;
}

int main(void)
{
    test_arm_disarm_acked_and_reported();
    test_disarm_in_flight_refused_unless_forced();
    test_commands_ignored_while_disarmed_reported_once();
    test_rotor_commands_clipped_and_stale_dropped();
    test_joint_commands_guarded_and_clipped();
    test_stale_joint_commands_dropped_like_rotor_commands();
    test_age_check_across_the_uint32_wrap();
    test_command_timeout_failsafe_flag_text_and_landing();
    test_failsafe_text_names_the_age();
    test_failsafe_stop_cuts_the_motors_at_once();
    test_failsafe_latches_commands_until_disarmed();
    test_sensor_frame_fields_and_flags();
    test_signing();
    printf("%d checks, %d failed\n", g_checks, g_fail);
    return g_fail ? 1 : 0;
}
