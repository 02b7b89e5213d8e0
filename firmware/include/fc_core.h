/*
 * fc_core: the flight controller's side of the DSAM link, transport-free, C99.
 *
 * A reference of what the flight controller does with the companion's commands, written to be
 * dropped into firmware: one struct holds all state (no dynamic allocation, no globals, no OS
 * calls); time comes in as an argument (microseconds since boot); frames leave through a write
 * callback the port supplies (UART, UDP, USB). The rules are those of the SITL's emulator:
 *
 *   - DSAM_ROTOR_SPEED_CMD is applied only when armed and not in failsafe, and only if fresh:
 *     its echoed sample_time_us is not in the FC's future (modulo the 2^32 wrap: ages of half
 *     the wrap or more are the future) and at most command_timeout_us old. Values in 0.1 rad/s
 *     are clipped to the rotor limits. The first ignored command is reported once (STATUSTEXT).
 *   - DSAM_JOINT_POSITION_CMD: the same guards and age check; NaN/Inf dropped (STATUSTEXT);
 *     clipped to the joint limits; becomes the servos' goal (joint_goal_new is set).
 *   - COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM (for us or broadcast): param1 >= 0.5 arms
 *     (rotors stay at 0 until the first rotor command, the command timer starts), refused with
 *     TEMPORARILY_REJECTED during a latched failsafe; param1 < 0.5 disarms, refused (DENIED)
 *     while the commanded thrust exceeds disarm_max_thrust_fraction of the weight unless
 *     param2 = 21196; non-finite params: DENIED; other commands: UNSUPPORTED.
 *   - Command-timeout failsafe: armed and no fresh rotor command for command_timeout_us: with
 *     FC_FAILSAFE_STOP the motors stop and the FC disarms at once; with FC_FAILSAFE_LAND the
 *     failsafe latches (rotor and joint commands ignored, arming refused, CMD_TIMEOUT flag,
 *     HEARTBEAT custom_mode 1 / MAV_STATE_CRITICAL) and the port's landing controller (a
 *     callback) flies the motors until it reports the touchdown (then disarm) or until
 *     land_max_duration_us (then the motors stop, disarm). Without a landing controller LAND
 *     behaves as STOP.
 *   - Out: DSAM_SENSOR on every fc_step that carries a sensor sample (IMU clipped to its
 *     ranges with the SATURATED flags, rotor speeds in 0.1 rad/s, joint angles, ARMED,
 *     CMD_TIMEOUT, ROTOR_/JOINT_STALE), HEARTBEAT at 1 Hz and at once on every status change,
 *     STATUSTEXT on events, COMMAND_ACK to the sender, TIMESYNC answers.
 *   - MAVLink 2 signing (optional, mavgen's C implementation): fc_enable_signing.
 */
#ifndef FC_CORE_H
#define FC_CORE_H

#include <stddef.h>
#include <stdint.h>

#include "dsam/mavlink.h"

#define FC_FORCE_DISARM_MAGIC 21196 /* COMMAND_LONG ARM_DISARM param2 that forces a disarm */
#define FC_MODE_OFFBOARD 0u         /* HEARTBEAT custom_mode: the companion commands the rotors */
#define FC_MODE_FAILSAFE_LAND 1u    /* the FC's own landing after a command timeout */

typedef enum { FC_FAILSAFE_LAND = 0, FC_FAILSAFE_STOP = 1 } fc_failsafe_action_t;

typedef struct fc fc_t;

/* Writes one complete MAVLink frame to the wire (the port's transport). */
typedef void (*fc_write_fn)(void *ctx, const uint8_t *frame, size_t len);

/* Sees every accepted message before the core handles it (logging, a port's extra messages). */
typedef void (*fc_rx_tap_fn)(void *ctx, const mavlink_message_t *msg);

/* The port's failsafe landing controller, called by fc_step while the LAND failsafe is active:
 * writes the motor commands (rad/s, clipped by the core) and returns 1 once landed. */
typedef int (*fc_land_fn)(void *ctx, const fc_t *fc, uint64_t now_us, float rotor_cmd_rad_s[4]);

typedef struct {
    uint8_t system_id, component_id; /* ours (1/1 in the SITL) */
    uint8_t mav_type, autopilot;     /* HEARTBEAT type and autopilot */
    uint32_t command_timeout_us;     /* 50000: no fresh rotor command for 50 ms -> failsafe */
    fc_failsafe_action_t failsafe_action;
    uint32_t land_max_duration_us;   /* the failsafe landing is cut after this */
    uint32_t telemetry_stale_us;     /* rotor/joint telemetry older than this: STALE flag */
    uint32_t heartbeat_period_us;    /* 1000000 */
    float rotor_speed_min_rad_s, rotor_speed_max_rad_s;
    float joint_min_rad[2], joint_max_rad[2];
    float thrust_per_w2_n[4];        /* body-z thrust per (rad/s)^2 of each rotor (nominal) */
    float weight_n;                  /* nominal mass x g */
    float disarm_max_thrust_fraction;
    float gyro_range_rad_s, accel_range_mps2;
} fc_config_t;

/* One sensor sample for the DSAM_SENSOR frame (the port's drivers fill it). */
typedef struct {
    uint64_t imu_time_us;           /* sample time of the IMU values, FC clock */
    float gyro_rad_s[3];            /* body frame FLU */
    float specific_force_mps2[3];
    int rotor_valid;                /* 0: no rotor telemetry yet (sent as 65535, stale) */
    float rotor_speed_rad_s[4];
    uint64_t rotor_time_us;
    int joint_valid;                /* 0: no encoder reading yet (sent as 0, stale) */
    float joint_angle_rad[2];
    uint64_t joint_time_us;
} fc_sensors_t;

typedef struct {
    uint32_t frames_ok, bad_crc, bad_signature, mavlink1_ignored;
    uint32_t frames_sent;
    uint32_t rotor_cmds_applied, rotor_cmds_ignored, rotor_cmds_stale, rotor_cmds_clipped;
    uint32_t joint_cmds_applied, joint_cmds_ignored, joint_cmds_stale, joint_cmds_nonfinite;
    uint32_t wrong_target, commands_long, arms, disarms, disarms_refused;
    uint32_t failsafes, failsafe_landings, failsafe_cuts, timesync_answered;
} fc_stats_t;

struct fc {
    fc_config_t cfg;
    fc_write_fn write;
    void *write_ctx;
    fc_land_fn land;
    void *land_ctx;
    fc_rx_tap_fn tap;
    void *tap_ctx;
    /* state */
    int armed;
    int failsafe;                   /* 1 while the LAND failsafe is latched */
    float rotor_cmd_rad_s[4];       /* to the motors now */
    float joint_goal_rad[2];
    int joint_goal_valid;
    int joint_goal_new;             /* set by a new goal; the port clears it once written */
    uint64_t now_us;                /* the last time given to the core */
    uint64_t t_fresh_us;            /* arrival of the last fresh rotor command (or arming) */
    uint64_t failsafe_t0_us;
    uint64_t next_heartbeat_us;
    uint32_t status_version, status_sent;
    int ignored_reported;
    fc_stats_t stats;
    /* MAVLink */
    mavlink_message_t rx_buf, rx_msg, tx_msg;
    mavlink_status_t rx_status, tx_status;
    mavlink_signing_t signing;
    mavlink_signing_streams_t signing_streams;
    uint8_t tx_frame[MAVLINK_MAX_PACKET_LEN];
};

/* The SITL's values (params/sitl/default.toml, params/vehicle/sim_nominal.toml). */
void fc_config_default(fc_config_t *cfg);

void fc_init(fc_t *fc, const fc_config_t *cfg, fc_write_fn write, void *write_ctx);
void fc_set_land_controller(fc_t *fc, fc_land_fn land, void *ctx);

/* MAVLink 2 signing: outgoing frames signed, incoming accepted only when signed with this key
 * (HEARTBEAT and RADIO_STATUS may pass unsigned). timestamp: 10 us units since 2015-01-01. */
void fc_enable_signing(fc_t *fc, const uint8_t key[32], uint8_t link_id, uint64_t timestamp);

/* Feed received bytes (one datagram, or any chunk of a UART stream); every complete frame is
 * handled at time now_us. Returns the number of messages accepted. */
int fc_handle_frame(fc_t *fc, uint64_t now_us, const uint8_t *data, size_t len);
/* Handle one already-parsed message. */
void fc_handle_message(fc_t *fc, uint64_t now_us, const mavlink_message_t *msg);

/* Advance to now_us: command timeout, failsafe landing, heartbeat; with sensors != NULL send a
 * DSAM_SENSOR frame of that sample. Call at least at the sensor frame rate. */
void fc_step(fc_t *fc, uint64_t now_us, const fc_sensors_t *sensors);

/* Is a command with this echoed sample time fresh at now_us? */
int fc_command_fresh(const fc_t *fc, uint64_t now_us, uint32_t sample_time_us);
float fc_commanded_thrust_n(const fc_t *fc);
/* HEARTBEAT fields now. */
void fc_heartbeat_status(const fc_t *fc, uint8_t *base_mode, uint32_t *custom_mode, uint8_t *system_status);

/* Encoders (into fc->tx_frame, then written); exposed for the port's own use. */
void fc_send_sensor(fc_t *fc, const fc_sensors_t *s);
void fc_send_heartbeat(fc_t *fc);
void fc_send_statustext(fc_t *fc, uint8_t severity, const char *text);

#endif
