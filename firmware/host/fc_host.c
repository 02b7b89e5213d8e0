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
 *   --plant H:P     fly against an outside plant (sitl/plant_server.py, `dsam-sitl --fc external`)
 *                   instead of the simplest one: real time at --rate-hz, each tick sends the
 *                   motor commands and the joint goal to the plant, which steps one frame and
 *                   answers with its samples (IMU mean of the frame, rotor telemetry, encoders,
 *                   their sample times: the plant's simulated clock is the FC clock); fc_land
 *                   flies the LAND failsafe (fc_land.c, the emulator's landing controller).
 *                   The datagrams (little endian, both sides' packing is in plant_encode /
 *                   plant_decode here and in sitl/plant_server.py):
 *                     command "DPC1" seq:u32 rotor_cmd_rad_s:f32[4] joint_goal_rad:f32[2]
 *                             goal_new:u8 armed:u8 failsafe:u8 pad:u8                  (36 B)
 *                     sample  "DPS1" seq:u32 imu_time_us:u64 gyro_rad_s:f32[3]
 *                             specific_force_mps2:f32[3] rotor_speed_rad_s:f32[4]
 *                             joint_angle_rad:f32[2] rotor_time_us:u64 joint_time_us:u64
 *                             rotor_valid:u8 joint_valid:u8 pad:u16                    (84 B)
 *                   A command without its sample within 10 ms is sent again (same seq: the
 *                   plant answers a repeated seq without stepping; the first one until the plant
 *                   is up, later ones for 5 s, then fc_host ends); a tick more than 20 ms late
 *                   is slipped (the plant's clock continues from where it is).
 * --rt-priority N: SCHED_FIFO at N (0: off; a warning on stderr if refused), as the SITL's loop.
 * With --key-hex (64 hex digits) frames are signed and only signed commands are accepted.
 * At exit one JSON line of counters goes to stdout.
 */
#define _POSIX_C_SOURCE 200809L
#include <arpa/inet.h>
#include <errno.h>
#include <math.h>
#include <netinet/in.h>
#include <poll.h>
#include <sched.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "dxl.h"
#include "fc_core.h"
#include "fc_land.h"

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

/* -- an outside plant over UDP (see --plant) ------------------------------------------- */
#define PLANT_CMD_LEN 36
#define PLANT_SAMPLE_LEN 84

typedef struct {
    int fd;
    struct sockaddr_in addr;
    uint32_t seq;
    unsigned long exchanges, resends, slips, bad_samples;
} plant_link_t;

static void put_f32(uint8_t *b, size_t *o, float v) { memcpy(b + *o, &v, 4); *o += 4; }
static void put_u32(uint8_t *b, size_t *o, uint32_t v) { memcpy(b + *o, &v, 4); *o += 4; }
static float get_f32(const uint8_t *b, size_t *o) { float v; memcpy(&v, b + *o, 4); *o += 4; return v; }
static uint32_t get_u32(const uint8_t *b, size_t *o) { uint32_t v; memcpy(&v, b + *o, 4); *o += 4; return v; }
static uint64_t get_u64(const uint8_t *b, size_t *o) { uint64_t v; memcpy(&v, b + *o, 8); *o += 8; return v; }

/* (the host is little endian: x86-64, aarch64) */
static size_t plant_encode(uint8_t b[PLANT_CMD_LEN], uint32_t seq, const fc_t *fc, int goal_new)
{
    size_t o = 0;
    memcpy(b, "DPC1", 4);
    o = 4;
    put_u32(b, &o, seq);
    for (int i = 0; i < 4; i++) put_f32(b, &o, fc->rotor_cmd_rad_s[i]);
    for (int j = 0; j < 2; j++) put_f32(b, &o, fc->joint_goal_rad[j]);
    b[o++] = (uint8_t)(goal_new != 0);
    b[o++] = (uint8_t)(fc->armed != 0);
    b[o++] = (uint8_t)(fc->failsafe != 0);
    b[o++] = 0;
    return o;
}

static int plant_decode(const uint8_t *b, size_t n, uint32_t *seq, fc_sensors_t *s)
{
    if (n != PLANT_SAMPLE_LEN || memcmp(b, "DPS1", 4)) return -1;
    size_t o = 4;
    memset(s, 0, sizeof(*s));
    *seq = get_u32(b, &o);
    s->imu_time_us = get_u64(b, &o);
    for (int i = 0; i < 3; i++) s->gyro_rad_s[i] = get_f32(b, &o);
    for (int i = 0; i < 3; i++) s->specific_force_mps2[i] = get_f32(b, &o);
    for (int i = 0; i < 4; i++) s->rotor_speed_rad_s[i] = get_f32(b, &o);
    for (int j = 0; j < 2; j++) s->joint_angle_rad[j] = get_f32(b, &o);
    s->rotor_time_us = get_u64(b, &o);
    s->joint_time_us = get_u64(b, &o);
    s->rotor_valid = b[o++];
    s->joint_valid = b[o++];
    return 0;
}

/* One exchange: the commands out, the plant's sample for them back (the companion's datagrams
 * are handled meanwhile at the FC time now_us). 0, or -1 if the plant did not answer for 5 s. */
static int plant_exchange(plant_link_t *pl, int fd, fc_t *fc, uint64_t now_us, int goal_new,
                          unsigned long *datagrams, fc_sensors_t *s)
{
    uint8_t cmd[PLANT_CMD_LEN], buf[256];
    size_t n = plant_encode(cmd, pl->seq, fc, goal_new);
    uint64_t t0 = mono_us(), resend_at = t0 + 10000u;
    if (sendto(pl->fd, cmd, n, 0, (const struct sockaddr *)&pl->addr, sizeof(pl->addr)) != (ssize_t)n) return -1;
    while (!g_stop) {
        struct pollfd p[2] = {{pl->fd, POLLIN, 0}, {fd, POLLIN, 0}};
        uint64_t now = mono_us();
        if (now >= resend_at) {
            if (pl->exchanges && now - t0 > 5000000u) return -1; /* the first answer: no limit */
            sendto(pl->fd, cmd, n, 0, (const struct sockaddr *)&pl->addr, sizeof(pl->addr));
            pl->resends++;
            resend_at = now + 10000u;
        }
        if (poll(p, 2, (int)((resend_at - now + 999u) / 1000u)) <= 0) continue;
        if (p[1].revents & POLLIN) drain(fd, fc, now_us, datagrams);
        if (!(p[0].revents & POLLIN)) continue;
        ssize_t k;
        while ((k = recv(pl->fd, buf, sizeof(buf), MSG_DONTWAIT)) > 0) {
            uint32_t seq;
            if (plant_decode(buf, (size_t)k, &seq, s)) {
                pl->bad_samples++;
            } else if (seq == pl->seq) {
                pl->seq++;
                pl->exchanges++;
                return 0;
            }
        }
    }
    return -1;
}

/* Real time against the outside plant until the deadline; fc_land flies the LAND failsafe. */
static int run_plant(const char *plant_addr, int fd, fc_t *fc, double rate_hz, uint64_t deadline,
                     unsigned long *datagrams, unsigned long *ticks, plant_link_t *pl)
{
    static fc_land_t land;
    fc_land_config_t lc;
    fc_land_config_default(&lc);
    fc_land_init(&land, &lc);
    if (fc->cfg.failsafe_action == FC_FAILSAFE_LAND) fc_set_land_controller(fc, fc_land_control, &land);
    if (parse_addr(plant_addr, &pl->addr)) {
        fprintf(stderr, "fc_host: bad --plant address %s\n", plant_addr);
        return 2;
    }
    pl->fd = socket(AF_INET, SOCK_DGRAM, 0);
    if (pl->fd < 0) return 1;
    uint64_t period = (uint64_t)(1e6 / rate_hz), next = mono_us(), t_us = 0;
    while (!g_stop && mono_us() < deadline) {
        uint64_t now = mono_us();
        if (now < next) {
            wait_readable(fd, (int)((next - now + 999u) / 1000u));
            drain(fd, fc, t_us, datagrams);
            continue;
        }
        if (now > next + 20000u) { /* descheduled: slip instead of a burst of ticks */
            next = now;
            pl->slips++;
        }
        next += period;
        int goal_new = fc->joint_goal_new;
        fc->joint_goal_new = 0;
        fc_sensors_t s;
        if (plant_exchange(pl, fd, fc, t_us, goal_new, datagrams, &s)) {
            if (!g_stop) fprintf(stderr, "fc_host: the plant at %s does not answer\n", plant_addr);
            break;
        }
        (*ticks)++;
        t_us = s.imu_time_us;
        fc_land_imu(&land, t_us, s.gyro_rad_s, s.specific_force_mps2, fc->armed, fc->failsafe);
        if (s.joint_valid) fc_land_joints(&land, s.joint_angle_rad);
        fc_step(fc, t_us, &s);
    }
    close(pl->fd);
    return 0;
}

int main(int argc, char **argv)
{
    const char *local = "127.0.0.1:14560", *remote = "127.0.0.1:14561", *key_hex = NULL;
    double duration_s = 10.0, rate_hz = 500.0;
    unsigned long stream_n = 0, sink_n = 0, batch = 200;
    unsigned long long t0_us = 0;
    const char *failsafe = "land", *plant_addr = NULL;
    int rt_priority = 0;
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
        else if (!strcmp(a, "--plant")) plant_addr = v;
        else if (!strcmp(a, "--rt-priority")) rt_priority = atoi(v);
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
    if (rt_priority > 0) {
        struct sched_param sp = {0};
        sp.sched_priority = rt_priority;
        if (sched_setscheduler(0, SCHED_FIFO, &sp) != 0)
            fprintf(stderr, "fc_host: SCHED_FIFO %d refused (%s): running unprioritised\n", rt_priority, strerror(errno));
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
    plant_link_t pl = {0};
    if (plant_addr) {
        int rc = run_plant(plant_addr, u.fd, &fc, rate_hz, deadline, &datagrams, &ticks, &pl);
        if (rc) return rc;
    } else if (stream_n) {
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
           "\"timesync_answered\": %u, \"failsafe_landings\": %u, \"failsafe_cuts\": %u, "
           "\"plant_exchanges\": %lu, \"plant_resends\": %lu, \"plant_slips\": %lu, \"plant_bad_samples\": %lu}\n",
           datagrams, st->frames_ok, st->bad_crc, st->bad_signature, st->mavlink1_ignored, st->frames_sent, u.sent,
           u.send_errors, streamed, t.rotor, t.joint, t.other, (unsigned long long)t.hash, ticks, dxl_bytes, fc.armed,
           st->rotor_cmds_applied, st->rotor_cmds_stale, st->rotor_cmds_ignored, st->joint_cmds_applied,
           st->failsafes, st->arms, st->disarms, st->timesync_answered, st->failsafe_landings, st->failsafe_cuts,
           pl.exchanges, pl.resends, pl.slips, pl.bad_samples);
    close(u.fd);
    return 0;
}
