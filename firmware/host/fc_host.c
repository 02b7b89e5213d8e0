/*
 * fc_host: the fc_core on POSIX UDP, in place of the SITL emulator's wire loop.
 *
 *   fc_host --local 127.0.0.1:14560 --remote 127.0.0.1:14561 [mode options]
 *
 * Modes
 *   fly (default)   real time at --rate-hz (500): the simplest plant (rotor speeds follow the
 *                   motor command with a 30 ms lag, joints slew to their goal at 3 rad/s, the
 *                   IMU reads level rest: gyro 0, specific force (0, 0, 9.81)); a DSAM_SENSOR
 *                   frame per tick; the joint goal is packed into the Dynamixel SYNC_WRITE
 *                   each tick (counted, no serial port). Runs for --duration-s.
 *   --stream N      wire test: N DSAM_SENSOR frames of a deterministic pattern (see
 *                   sensor_pattern; the test recomputes it), in batches of --batch frames,
 *                   each batch released by any datagram from the peer (flow control, so that
 *                   no datagram is lost to a full socket buffer and only decoding is tested).
 *   --sink N        wire test: receive until N DSAM rotor/joint commands were decoded (or
 *                   --duration-s); a HEARTBEAT after every --batch of them releases the peer's
 *                   next batch; prints an FNV-1a 64 hash of the decoded command fields.
 * With --key-hex (64 hex digits) frames are signed and only signed commands are accepted.
 * At exit one JSON line of counters goes to stdout.
 */
#define _POSIX_C_SOURCE 200809L
#include <arpa/inet.h>
#include <errno.h>
#include <math.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "dxl.h"
#include "fc_core.h"

typedef struct {
    int fd;
    struct sockaddr_in remote;
    unsigned long sent, send_errors;
} udp_t;

static volatile sig_atomic_t g_stop = 0;
static void on_signal(int sig) { (void)sig; g_stop = 1; }

static int parse_addr(const char *s, struct sockaddr_in *a)
{
    char host[64];
    const char *colon = strrchr(s, ':');
    if (!colon || (size_t)(colon - s) >= sizeof(host)) return -1;
    memcpy(host, s, (size_t)(colon - s));
    host[colon - s] = '\0';
    memset(a, 0, sizeof(*a));
    a->sin_family = AF_INET;
    a->sin_port = htons((uint16_t)atoi(colon + 1));
    return inet_pton(AF_INET, host, &a->sin_addr) == 1 ? 0 : -1;
}

static void udp_write(void *ctx, const uint8_t *frame, size_t len)
{
    udp_t *u = (udp_t *)ctx;
    if (sendto(u->fd, frame, len, 0, (const struct sockaddr *)&u->remote, sizeof(u->remote)) == (ssize_t)len)
        u->sent++;
    else
        u->send_errors++;
}

static uint64_t mono_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

/* -- wire-test pattern and hash (tests/firmware recompute both) -------------------------- */
static void sensor_pattern(uint64_t k, uint64_t t0_us, fc_sensors_t *s)
{
    memset(s, 0, sizeof(*s));
    s->imu_time_us = t0_us + 2000u * k;
    for (int i = 0; i < 3; i++) {
        s->gyro_rad_s[i] = (float)((int)((k * 7u + (uint64_t)i * 3u) % 2001u) - 1000) * 0.01f;
        s->specific_force_mps2[i] = (float)((int)((k * 13u + (uint64_t)i * 5u) % 3001u) - 1500) * 0.01f;
    }
    if (k % 97u == 0) s->gyro_rad_s[0] = 40.0f; /* beyond the gyro range: clipped, flagged */
    s->rotor_valid = (k % 7u) != 3u;
    s->joint_valid = (k % 11u) != 4u;
    for (int i = 0; i < 4; i++)
        s->rotor_speed_rad_s[i] = (k % 5u == 0) ? 0.0f : (float)((k * 31u + (uint64_t)i * 17u) % 65535u) / 10.0f;
    for (int j = 0; j < 2; j++)
        s->joint_angle_rad[j] = (float)((int)((k * 19u + (uint64_t)j * 7u) % 6283u) - 3141) * 0.001f;
    s->rotor_time_us = s->imu_time_us;
    s->joint_time_us = s->imu_time_us;
}

typedef struct {
    uint64_t hash;
    unsigned long rotor, joint, other;
} tap_t;

static void fnv(uint64_t *h, const void *p, size_t n)
{
    const uint8_t *b = (const uint8_t *)p;
    for (size_t i = 0; i < n; i++) {
        *h ^= b[i];
        *h *= 1099511628211ull;
    }
}

static void fnv_u32(uint64_t *h, uint32_t v)
{
    uint8_t b[4] = {(uint8_t)v, (uint8_t)(v >> 8), (uint8_t)(v >> 16), (uint8_t)(v >> 24)};
    fnv(h, b, 4);
}

static void tap(void *ctx, const mavlink_message_t *msg)
{
    tap_t *t = (tap_t *)ctx;
    if (msg->msgid == MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD) {
        mavlink_dsam_rotor_speed_cmd_t m;
        mavlink_msg_dsam_rotor_speed_cmd_decode(msg, &m);
        fnv_u32(&t->hash, msg->msgid);
        fnv_u32(&t->hash, m.sample_time_us);
        for (int i = 0; i < 4; i++) fnv_u32(&t->hash, m.rotor_speed_cmd_decirad_s[i]);
        t->rotor++;
    } else if (msg->msgid == MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD) {
        mavlink_dsam_joint_position_cmd_t m;
        mavlink_msg_dsam_joint_position_cmd_decode(msg, &m);
        fnv_u32(&t->hash, msg->msgid);
        fnv_u32(&t->hash, m.sample_time_us);
        for (int j = 0; j < 2; j++) {
            uint32_t bits;
            memcpy(&bits, &m.joint_pos_cmd_rad[j], 4);
            fnv_u32(&t->hash, bits);
        }
        t->joint++;
    } else {
        t->other++;
    }
}

/* -- the simplest plant ---------------------------------------------------------------- */
typedef struct {
    float w[4], eta[2];
} plant_t;

static void plant_step(plant_t *p, const fc_t *fc, float dt)
{
    float a = 1.0f - expf(-dt / 0.03f);
    for (int i = 0; i < 4; i++) p->w[i] += a * (fc->rotor_cmd_rad_s[i] - p->w[i]);
    if (fc->joint_goal_valid) {
        for (int j = 0; j < 2; j++) {
            float e = fc->joint_goal_rad[j] - p->eta[j], lim = 3.0f * dt;
            p->eta[j] += e > lim ? lim : (e < -lim ? -lim : e);
        }
    }
}

static int hexkey(const char *s, uint8_t key[32])
{
    if (strlen(s) != 64) return -1;
    for (int i = 0; i < 32; i++) {
        unsigned v;
        if (sscanf(s + 2 * i, "%2x", &v) != 1) return -1;
        key[i] = (uint8_t)v;
    }
    return 0;
}

static void drain(int fd, fc_t *fc, uint64_t now_us, unsigned long *datagrams)
{
    uint8_t buf[2048];
    for (;;) {
        ssize_t n = recv(fd, buf, sizeof(buf), MSG_DONTWAIT);
        if (n <= 0) break;
        (*datagrams)++;
        fc_handle_frame(fc, now_us, buf, (size_t)n);
    }
}

static int wait_readable(int fd, int timeout_ms)
{
    struct pollfd p = {fd, POLLIN, 0};
    return poll(&p, 1, timeout_ms);
}

int main(int argc, char **argv)
{
    const char *local = "127.0.0.1:14560", *remote = "127.0.0.1:14561", *key_hex = NULL;
    double duration_s = 10.0, rate_hz = 500.0;
    unsigned long stream_n = 0, sink_n = 0, batch = 200;
    unsigned long long t0_us = 0;
    const char *failsafe = "land";
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!v) { fprintf(stderr, "fc_host: %s needs a value\n", a); return 2; }
        if (!strcmp(a, "--local")) local = v;
        else if (!strcmp(a, "--remote")) remote = v;
        else if (!strcmp(a, "--duration-s")) duration_s = atof(v);
        else if (!strcmp(a, "--rate-hz")) rate_hz = atof(v);
        else if (!strcmp(a, "--stream")) stream_n = strtoul(v, NULL, 10);
        else if (!strcmp(a, "--sink")) sink_n = strtoul(v, NULL, 10);
        else if (!strcmp(a, "--batch")) batch = strtoul(v, NULL, 10);
        else if (!strcmp(a, "--t0-us")) t0_us = strtoull(v, NULL, 10);
        else if (!strcmp(a, "--key-hex")) key_hex = v;
        else if (!strcmp(a, "--failsafe")) failsafe = v;
        else { fprintf(stderr, "fc_host: unknown option %s\n", a); return 2; }
        i++;
    }
    if (batch == 0) batch = 1;
    udp_t u = {0};
    struct sockaddr_in la;
    if (parse_addr(local, &la) || parse_addr(remote, &u.remote)) {
        fprintf(stderr, "fc_host: bad address\n");
        return 2;
    }
    u.fd = socket(AF_INET, SOCK_DGRAM, 0);
    int rcv = 1 << 22;
    setsockopt(u.fd, SOL_SOCKET, SO_RCVBUF, &rcv, sizeof(rcv));
    if (u.fd < 0 || bind(u.fd, (struct sockaddr *)&la, sizeof(la)) != 0) {
        fprintf(stderr, "fc_host: cannot bind %s: %s\n", local, strerror(errno));
        return 1;
    }
    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);

    fc_config_t cfg;
    fc_config_default(&cfg);
    cfg.failsafe_action = strcmp(failsafe, "stop") ? FC_FAILSAFE_LAND : FC_FAILSAFE_STOP;
    static fc_t fc; /* large (parser buffers): not on the stack */
    fc_init(&fc, &cfg, udp_write, &u);
    tap_t t = {14695981039346656037ull, 0, 0, 0};
    fc.tap = tap;
    fc.tap_ctx = &t;
    if (key_hex) {
        uint8_t key[32];
        if (hexkey(key_hex, key)) { fprintf(stderr, "fc_host: --key-hex needs 64 hex digits\n"); return 2; }
        /* 10 us units since 2015-01-01 from the wall clock, as the MAVLink signing spec asks */
        uint64_t ts = ((uint64_t)time(NULL) - 1420070400u) * 100000u;
        fc_enable_signing(&fc, key, 0, ts);
    }
    printf("{\"ready\": true}\n");
    fflush(stdout);

    unsigned long datagrams = 0, ticks = 0, dxl_bytes = 0, streamed = 0;
    uint64_t start = mono_us(), deadline = start + (uint64_t)(duration_s * 1e6);
    if (stream_n) {
        /* wait for the peer's first datagram, then send batch after batch */
        while (!g_stop && streamed < stream_n && mono_us() < deadline) {
            if (wait_readable(u.fd, 100) <= 0) continue;
            drain(u.fd, &fc, t0_us + 2000u * streamed, &datagrams);
            for (unsigned long b = 0; b < batch && streamed < stream_n; b++, streamed++) {
                fc_sensors_t s;
                sensor_pattern(streamed, t0_us, &s);
                fc.now_us = s.imu_time_us;
                fc_send_sensor(&fc, &s);
            }
        }
    } else if (sink_n) {
        unsigned long released = 0;
        while (!g_stop && t.rotor + t.joint < sink_n && mono_us() < deadline) {
            if (wait_readable(u.fd, 100) <= 0) continue;
            drain(u.fd, &fc, mono_us() - start, &datagrams);
            unsigned long got = (t.rotor + t.joint) / batch;
            for (; released < got; released++) fc_send_heartbeat(&fc);
        }
    } else {
        plant_t p = {{0}, {0}};
        dxl_joints_t dj;
        dxl_joints_default(&dj);
        uint64_t period = (uint64_t)(1e6 / rate_hz), next = start + period;
        while (!g_stop && mono_us() < deadline) {
            uint64_t now = mono_us();
            if (now < next) {
                wait_readable(u.fd, (int)((next - now + 999u) / 1000u));
                drain(u.fd, &fc, mono_us() - start, &datagrams);
                continue;
            }
            next += period;
            ticks++;
            uint64_t t_us = now - start;
            plant_step(&p, &fc, (float)period * 1e-6f);
            fc_sensors_t s = {0};
            s.imu_time_us = t_us;
            s.specific_force_mps2[2] = 9.81f;
            s.rotor_valid = s.joint_valid = 1;
            memcpy(s.rotor_speed_rad_s, p.w, sizeof(p.w));
            memcpy(s.joint_angle_rad, p.eta, sizeof(p.eta));
            s.rotor_time_us = s.joint_time_us = t_us;
            fc_step(&fc, t_us, &s);
            if (fc.joint_goal_new) {
                uint8_t pkt[DXL_MAX_PACKET];
                dxl_bytes += dxl_write_goal_positions(pkt, sizeof(pkt), &dj, fc.joint_goal_rad);
                fc.joint_goal_new = 0;
            }
        }
    }
    const fc_stats_t *st = &fc.stats;
    printf("{\"datagrams_in\": %lu, \"frames_ok\": %u, \"bad_crc\": %u, \"bad_signature\": %u, "
           "\"mavlink1_ignored\": %u, \"frames_sent\": %u, \"udp_sent\": %lu, \"udp_send_errors\": %lu, "
           "\"streamed\": %lu, \"rotor_cmds\": %lu, \"joint_cmds\": %lu, \"other_msgs\": %lu, "
           "\"hash\": \"%016llx\", \"ticks\": %lu, \"dxl_bytes\": %lu, \"armed\": %d, "
           "\"rotor_cmds_applied\": %u, \"rotor_cmds_stale\": %u, \"rotor_cmds_ignored\": %u, "
           "\"joint_cmds_applied\": %u, \"failsafes\": %u, \"arms\": %u, \"disarms\": %u, "
           "\"timesync_answered\": %u}\n",
           datagrams, st->frames_ok, st->bad_crc, st->bad_signature, st->mavlink1_ignored, st->frames_sent, u.sent,
           u.send_errors, streamed, t.rotor, t.joint, t.other, (unsigned long long)t.hash, ticks, dxl_bytes, fc.armed,
           st->rotor_cmds_applied, st->rotor_cmds_stale, st->rotor_cmds_ignored, st->joint_cmds_applied,
           st->failsafes, st->arms, st->disarms, st->timesync_answered);
    close(u.fd);
    return 0;
}
