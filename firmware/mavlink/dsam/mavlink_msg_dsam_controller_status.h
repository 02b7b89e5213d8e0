#pragma once
// MESSAGE DSAM_CONTROLLER_STATUS PACKING

#include <stdint.h>

#define MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS 28403

MAVPACKED(
typedef struct __mavlink_dsam_controller_status_t {
 uint32_t time_boot_ms; /*< [ms] Companion time since its start, ms.*/
 float ee_pos_err_m; /*< [m] Norm of the end-effector position error (reference minus estimate), m.*/
 float tick_latency_ms; /*< [ms] Latency of the last control tick (sensor frame in to command out), ms.*/
 float nmpc_solve_ms; /*< [ms] Duration of the last NMPC solve, ms.*/
 uint16_t failsafe_flags; /*<  Active failsafe causes.*/
 uint16_t deadline_misses; /*<  Control ticks that missed their deadline since start.*/
 uint8_t state; /*<  State of the companion's flight state machine.*/
 uint16_t ekf_rejected_poses; /*<  Mocap poses the estimator rejected since start (gated and re-anchored; saturates at 65535).*/
 uint16_t ekf_reanchors; /*<  Times the estimator re-anchored on the mocap since start (saturates at 65535).*/
 float ekf_nis_mean; /*<  Mean normalised innovation squared of the estimator's window of mocap poses (6 when consistent; NaN until the window is full).*/
}) mavlink_dsam_controller_status_t;

#define MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN 29
#define MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_MIN_LEN 21
#define MAVLINK_MSG_ID_28403_LEN 29
#define MAVLINK_MSG_ID_28403_MIN_LEN 21

#define MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_CRC 26
#define MAVLINK_MSG_ID_28403_CRC 26



#if MAVLINK_COMMAND_24BIT
#define MAVLINK_MESSAGE_INFO_DSAM_CONTROLLER_STATUS { \
    28403, \
    "DSAM_CONTROLLER_STATUS", \
    10, \
    {  { "time_boot_ms", NULL, MAVLINK_TYPE_UINT32_T, 0, 0, offsetof(mavlink_dsam_controller_status_t, time_boot_ms) }, \
         { "state", NULL, MAVLINK_TYPE_UINT8_T, 0, 20, offsetof(mavlink_dsam_controller_status_t, state) }, \
         { "failsafe_flags", NULL, MAVLINK_TYPE_UINT16_T, 0, 16, offsetof(mavlink_dsam_controller_status_t, failsafe_flags) }, \
         { "ee_pos_err_m", NULL, MAVLINK_TYPE_FLOAT, 0, 4, offsetof(mavlink_dsam_controller_status_t, ee_pos_err_m) }, \
         { "tick_latency_ms", NULL, MAVLINK_TYPE_FLOAT, 0, 8, offsetof(mavlink_dsam_controller_status_t, tick_latency_ms) }, \
         { "nmpc_solve_ms", NULL, MAVLINK_TYPE_FLOAT, 0, 12, offsetof(mavlink_dsam_controller_status_t, nmpc_solve_ms) }, \
         { "deadline_misses", NULL, MAVLINK_TYPE_UINT16_T, 0, 18, offsetof(mavlink_dsam_controller_status_t, deadline_misses) }, \
         { "ekf_rejected_poses", NULL, MAVLINK_TYPE_UINT16_T, 0, 21, offsetof(mavlink_dsam_controller_status_t, ekf_rejected_poses) }, \
         { "ekf_reanchors", NULL, MAVLINK_TYPE_UINT16_T, 0, 23, offsetof(mavlink_dsam_controller_status_t, ekf_reanchors) }, \
         { "ekf_nis_mean", NULL, MAVLINK_TYPE_FLOAT, 0, 25, offsetof(mavlink_dsam_controller_status_t, ekf_nis_mean) }, \
         } \
}
#else
#define MAVLINK_MESSAGE_INFO_DSAM_CONTROLLER_STATUS { \
    "DSAM_CONTROLLER_STATUS", \
    10, \
    {  { "time_boot_ms", NULL, MAVLINK_TYPE_UINT32_T, 0, 0, offsetof(mavlink_dsam_controller_status_t, time_boot_ms) }, \
         { "state", NULL, MAVLINK_TYPE_UINT8_T, 0, 20, offsetof(mavlink_dsam_controller_status_t, state) }, \
         { "failsafe_flags", NULL, MAVLINK_TYPE_UINT16_T, 0, 16, offsetof(mavlink_dsam_controller_status_t, failsafe_flags) }, \
         { "ee_pos_err_m", NULL, MAVLINK_TYPE_FLOAT, 0, 4, offsetof(mavlink_dsam_controller_status_t, ee_pos_err_m) }, \
         { "tick_latency_ms", NULL, MAVLINK_TYPE_FLOAT, 0, 8, offsetof(mavlink_dsam_controller_status_t, tick_latency_ms) }, \
         { "nmpc_solve_ms", NULL, MAVLINK_TYPE_FLOAT, 0, 12, offsetof(mavlink_dsam_controller_status_t, nmpc_solve_ms) }, \
         { "deadline_misses", NULL, MAVLINK_TYPE_UINT16_T, 0, 18, offsetof(mavlink_dsam_controller_status_t, deadline_misses) }, \
         { "ekf_rejected_poses", NULL, MAVLINK_TYPE_UINT16_T, 0, 21, offsetof(mavlink_dsam_controller_status_t, ekf_rejected_poses) }, \
         { "ekf_reanchors", NULL, MAVLINK_TYPE_UINT16_T, 0, 23, offsetof(mavlink_dsam_controller_status_t, ekf_reanchors) }, \
         { "ekf_nis_mean", NULL, MAVLINK_TYPE_FLOAT, 0, 25, offsetof(mavlink_dsam_controller_status_t, ekf_nis_mean) }, \
         } \
}
#endif

/**
 * @brief Pack a dsam_controller_status message
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param msg The MAVLink message to compress the data into
 *
 * @param time_boot_ms [ms] Companion time since its start, ms.
 * @param state  State of the companion's flight state machine.
 * @param failsafe_flags  Active failsafe causes.
 * @param ee_pos_err_m [m] Norm of the end-effector position error (reference minus estimate), m.
 * @param tick_latency_ms [ms] Latency of the last control tick (sensor frame in to command out), ms.
 * @param nmpc_solve_ms [ms] Duration of the last NMPC solve, ms.
 * @param deadline_misses  Control ticks that missed their deadline since start.
 * @param ekf_rejected_poses  Mocap poses the estimator rejected since start (gated and re-anchored; saturates at 65535).
 * @param ekf_reanchors  Times the estimator re-anchored on the mocap since start (saturates at 65535).
 * @param ekf_nis_mean  Mean normalised innovation squared of the estimator's window of mocap poses (6 when consistent; NaN until the window is full).
 * @return length of the message in bytes (excluding serial stream start sign)
 */
static inline uint16_t mavlink_msg_dsam_controller_status_pack(uint8_t system_id, uint8_t component_id, mavlink_message_t* msg,
                               uint32_t time_boot_ms, uint8_t state, uint16_t failsafe_flags, float ee_pos_err_m, float tick_latency_ms, float nmpc_solve_ms, uint16_t deadline_misses, uint16_t ekf_rejected_poses, uint16_t ekf_reanchors, float ekf_nis_mean)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char buf[MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN];
    _mav_put_uint32_t(buf, 0, time_boot_ms);
    _mav_put_float(buf, 4, ee_pos_err_m);
    _mav_put_float(buf, 8, tick_latency_ms);
    _mav_put_float(buf, 12, nmpc_solve_ms);
    _mav_put_uint16_t(buf, 16, failsafe_flags);
    _mav_put_uint16_t(buf, 18, deadline_misses);
    _mav_put_uint8_t(buf, 20, state);
    _mav_put_uint16_t(buf, 21, ekf_rejected_poses);
    _mav_put_uint16_t(buf, 23, ekf_reanchors);
    _mav_put_float(buf, 25, ekf_nis_mean);

        memcpy(_MAV_PAYLOAD_NON_CONST(msg), buf, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN);
#else
    mavlink_dsam_controller_status_t packet;
    packet.time_boot_ms = time_boot_ms;
    packet.ee_pos_err_m = ee_pos_err_m;
    packet.tick_latency_ms = tick_latency_ms;
    packet.nmpc_solve_ms = nmpc_solve_ms;
    packet.failsafe_flags = failsafe_flags;
    packet.deadline_misses = deadline_misses;
    packet.state = state;
    packet.ekf_rejected_poses = ekf_rejected_poses;
    packet.ekf_reanchors = ekf_reanchors;
    packet.ekf_nis_mean = ekf_nis_mean;

        memcpy(_MAV_PAYLOAD_NON_CONST(msg), &packet, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN);
#endif

    msg->msgid = MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS;
    return mavlink_finalize_message(msg, system_id, component_id, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_MIN_LEN, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_CRC);
}

/**
 * @brief Pack a dsam_controller_status message
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param status MAVLink status structure
 * @param msg The MAVLink message to compress the data into
 *
 * @param time_boot_ms [ms] Companion time since its start, ms.
 * @param state  State of the companion's flight state machine.
 * @param failsafe_flags  Active failsafe causes.
 * @param ee_pos_err_m [m] Norm of the end-effector position error (reference minus estimate), m.
 * @param tick_latency_ms [ms] Latency of the last control tick (sensor frame in to command out), ms.
 * @param nmpc_solve_ms [ms] Duration of the last NMPC solve, ms.
 * @param deadline_misses  Control ticks that missed their deadline since start.
 * @param ekf_rejected_poses  Mocap poses the estimator rejected since start (gated and re-anchored; saturates at 65535).
 * @param ekf_reanchors  Times the estimator re-anchored on the mocap since start (saturates at 65535).
 * @param ekf_nis_mean  Mean normalised innovation squared of the estimator's window of mocap poses (6 when consistent; NaN until the window is full).
 * @return length of the message in bytes (excluding serial stream start sign)
 */
static inline uint16_t mavlink_msg_dsam_controller_status_pack_status(uint8_t system_id, uint8_t component_id, mavlink_status_t *_status, mavlink_message_t* msg,
                               uint32_t time_boot_ms, uint8_t state, uint16_t failsafe_flags, float ee_pos_err_m, float tick_latency_ms, float nmpc_solve_ms, uint16_t deadline_misses, uint16_t ekf_rejected_poses, uint16_t ekf_reanchors, float ekf_nis_mean)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char buf[MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN];
    _mav_put_uint32_t(buf, 0, time_boot_ms);
    _mav_put_float(buf, 4, ee_pos_err_m);
    _mav_put_float(buf, 8, tick_latency_ms);
    _mav_put_float(buf, 12, nmpc_solve_ms);
    _mav_put_uint16_t(buf, 16, failsafe_flags);
    _mav_put_uint16_t(buf, 18, deadline_misses);
    _mav_put_uint8_t(buf, 20, state);
    _mav_put_uint16_t(buf, 21, ekf_rejected_poses);
    _mav_put_uint16_t(buf, 23, ekf_reanchors);
    _mav_put_float(buf, 25, ekf_nis_mean);

        memcpy(_MAV_PAYLOAD_NON_CONST(msg), buf, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN);
#else
    mavlink_dsam_controller_status_t packet;
    packet.time_boot_ms = time_boot_ms;
    packet.ee_pos_err_m = ee_pos_err_m;
    packet.tick_latency_ms = tick_latency_ms;
    packet.nmpc_solve_ms = nmpc_solve_ms;
    packet.failsafe_flags = failsafe_flags;
    packet.deadline_misses = deadline_misses;
    packet.state = state;
    packet.ekf_rejected_poses = ekf_rejected_poses;
    packet.ekf_reanchors = ekf_reanchors;
    packet.ekf_nis_mean = ekf_nis_mean;

        memcpy(_MAV_PAYLOAD_NON_CONST(msg), &packet, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN);
#endif

    msg->msgid = MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS;
#if MAVLINK_CRC_EXTRA
    return mavlink_finalize_message_buffer(msg, system_id, component_id, _status, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_MIN_LEN, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_CRC);
#else
    return mavlink_finalize_message_buffer(msg, system_id, component_id, _status, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_MIN_LEN, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN);
#endif
}

/**
 * @brief Pack a dsam_controller_status message on a channel
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param chan The MAVLink channel this message will be sent over
 * @param msg The MAVLink message to compress the data into
 * @param time_boot_ms [ms] Companion time since its start, ms.
 * @param state  State of the companion's flight state machine.
 * @param failsafe_flags  Active failsafe causes.
 * @param ee_pos_err_m [m] Norm of the end-effector position error (reference minus estimate), m.
 * @param tick_latency_ms [ms] Latency of the last control tick (sensor frame in to command out), ms.
 * @param nmpc_solve_ms [ms] Duration of the last NMPC solve, ms.
 * @param deadline_misses  Control ticks that missed their deadline since start.
 * @param ekf_rejected_poses  Mocap poses the estimator rejected since start (gated and re-anchored; saturates at 65535).
 * @param ekf_reanchors  Times the estimator re-anchored on the mocap since start (saturates at 65535).
 * @param ekf_nis_mean  Mean normalised innovation squared of the estimator's window of mocap poses (6 when consistent; NaN until the window is full).
 * @return length of the message in bytes (excluding serial stream start sign)
 */
static inline uint16_t mavlink_msg_dsam_controller_status_pack_chan(uint8_t system_id, uint8_t component_id, uint8_t chan,
                               mavlink_message_t* msg,
                                   uint32_t time_boot_ms,uint8_t state,uint16_t failsafe_flags,float ee_pos_err_m,float tick_latency_ms,float nmpc_solve_ms,uint16_t deadline_misses,uint16_t ekf_rejected_poses,uint16_t ekf_reanchors,float ekf_nis_mean)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char buf[MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN];
    _mav_put_uint32_t(buf, 0, time_boot_ms);
    _mav_put_float(buf, 4, ee_pos_err_m);
    _mav_put_float(buf, 8, tick_latency_ms);
    _mav_put_float(buf, 12, nmpc_solve_ms);
    _mav_put_uint16_t(buf, 16, failsafe_flags);
    _mav_put_uint16_t(buf, 18, deadline_misses);
    _mav_put_uint8_t(buf, 20, state);
    _mav_put_uint16_t(buf, 21, ekf_rejected_poses);
    _mav_put_uint16_t(buf, 23, ekf_reanchors);
    _mav_put_float(buf, 25, ekf_nis_mean);

        memcpy(_MAV_PAYLOAD_NON_CONST(msg), buf, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN);
#else
    mavlink_dsam_controller_status_t packet;
    packet.time_boot_ms = time_boot_ms;
    packet.ee_pos_err_m = ee_pos_err_m;
    packet.tick_latency_ms = tick_latency_ms;
    packet.nmpc_solve_ms = nmpc_solve_ms;
    packet.failsafe_flags = failsafe_flags;
    packet.deadline_misses = deadline_misses;
    packet.state = state;
    packet.ekf_rejected_poses = ekf_rejected_poses;
    packet.ekf_reanchors = ekf_reanchors;
    packet.ekf_nis_mean = ekf_nis_mean;

        memcpy(_MAV_PAYLOAD_NON_CONST(msg), &packet, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN);
#endif

    msg->msgid = MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS;
    return mavlink_finalize_message_chan(msg, system_id, component_id, chan, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_MIN_LEN, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_CRC);
}

/**
 * @brief Encode a dsam_controller_status struct
 *
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param msg The MAVLink message to compress the data into
 * @param dsam_controller_status C-struct to read the message contents from
 */
static inline uint16_t mavlink_msg_dsam_controller_status_encode(uint8_t system_id, uint8_t component_id, mavlink_message_t* msg, const mavlink_dsam_controller_status_t* dsam_controller_status)
{
    return mavlink_msg_dsam_controller_status_pack(system_id, component_id, msg, dsam_controller_status->time_boot_ms, dsam_controller_status->state, dsam_controller_status->failsafe_flags, dsam_controller_status->ee_pos_err_m, dsam_controller_status->tick_latency_ms, dsam_controller_status->nmpc_solve_ms, dsam_controller_status->deadline_misses, dsam_controller_status->ekf_rejected_poses, dsam_controller_status->ekf_reanchors, dsam_controller_status->ekf_nis_mean);
}

/**
 * @brief Encode a dsam_controller_status struct on a channel
 *
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param chan The MAVLink channel this message will be sent over
 * @param msg The MAVLink message to compress the data into
 * @param dsam_controller_status C-struct to read the message contents from
 */
static inline uint16_t mavlink_msg_dsam_controller_status_encode_chan(uint8_t system_id, uint8_t component_id, uint8_t chan, mavlink_message_t* msg, const mavlink_dsam_controller_status_t* dsam_controller_status)
{
    return mavlink_msg_dsam_controller_status_pack_chan(system_id, component_id, chan, msg, dsam_controller_status->time_boot_ms, dsam_controller_status->state, dsam_controller_status->failsafe_flags, dsam_controller_status->ee_pos_err_m, dsam_controller_status->tick_latency_ms, dsam_controller_status->nmpc_solve_ms, dsam_controller_status->deadline_misses, dsam_controller_status->ekf_rejected_poses, dsam_controller_status->ekf_reanchors, dsam_controller_status->ekf_nis_mean);
}

/**
 * @brief Encode a dsam_controller_status struct with provided status structure
 *
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param status MAVLink status structure
 * @param msg The MAVLink message to compress the data into
 * @param dsam_controller_status C-struct to read the message contents from
 */
static inline uint16_t mavlink_msg_dsam_controller_status_encode_status(uint8_t system_id, uint8_t component_id, mavlink_status_t* _status, mavlink_message_t* msg, const mavlink_dsam_controller_status_t* dsam_controller_status)
{
    return mavlink_msg_dsam_controller_status_pack_status(system_id, component_id, _status, msg,  dsam_controller_status->time_boot_ms, dsam_controller_status->state, dsam_controller_status->failsafe_flags, dsam_controller_status->ee_pos_err_m, dsam_controller_status->tick_latency_ms, dsam_controller_status->nmpc_solve_ms, dsam_controller_status->deadline_misses, dsam_controller_status->ekf_rejected_poses, dsam_controller_status->ekf_reanchors, dsam_controller_status->ekf_nis_mean);
}

/**
 * @brief Send a dsam_controller_status message
 * @param chan MAVLink channel to send the message
 *
 * @param time_boot_ms [ms] Companion time since its start, ms.
 * @param state  State of the companion's flight state machine.
 * @param failsafe_flags  Active failsafe causes.
 * @param ee_pos_err_m [m] Norm of the end-effector position error (reference minus estimate), m.
 * @param tick_latency_ms [ms] Latency of the last control tick (sensor frame in to command out), ms.
 * @param nmpc_solve_ms [ms] Duration of the last NMPC solve, ms.
 * @param deadline_misses  Control ticks that missed their deadline since start.
 * @param ekf_rejected_poses  Mocap poses the estimator rejected since start (gated and re-anchored; saturates at 65535).
 * @param ekf_reanchors  Times the estimator re-anchored on the mocap since start (saturates at 65535).
 * @param ekf_nis_mean  Mean normalised innovation squared of the estimator's window of mocap poses (6 when consistent; NaN until the window is full).
 */
#ifdef MAVLINK_USE_CONVENIENCE_FUNCTIONS

static inline void mavlink_msg_dsam_controller_status_send(mavlink_channel_t chan, uint32_t time_boot_ms, uint8_t state, uint16_t failsafe_flags, float ee_pos_err_m, float tick_latency_ms, float nmpc_solve_ms, uint16_t deadline_misses, uint16_t ekf_rejected_poses, uint16_t ekf_reanchors, float ekf_nis_mean)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char buf[MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN];
    _mav_put_uint32_t(buf, 0, time_boot_ms);
    _mav_put_float(buf, 4, ee_pos_err_m);
    _mav_put_float(buf, 8, tick_latency_ms);
    _mav_put_float(buf, 12, nmpc_solve_ms);
    _mav_put_uint16_t(buf, 16, failsafe_flags);
    _mav_put_uint16_t(buf, 18, deadline_misses);
    _mav_put_uint8_t(buf, 20, state);
    _mav_put_uint16_t(buf, 21, ekf_rejected_poses);
    _mav_put_uint16_t(buf, 23, ekf_reanchors);
    _mav_put_float(buf, 25, ekf_nis_mean);

    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS, buf, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_MIN_LEN, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_CRC);
#else
    mavlink_dsam_controller_status_t packet;
    packet.time_boot_ms = time_boot_ms;
    packet.ee_pos_err_m = ee_pos_err_m;
    packet.tick_latency_ms = tick_latency_ms;
    packet.nmpc_solve_ms = nmpc_solve_ms;
    packet.failsafe_flags = failsafe_flags;
    packet.deadline_misses = deadline_misses;
    packet.state = state;
    packet.ekf_rejected_poses = ekf_rejected_poses;
    packet.ekf_reanchors = ekf_reanchors;
    packet.ekf_nis_mean = ekf_nis_mean;

    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS, (const char *)&packet, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_MIN_LEN, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_CRC);
#endif
}

/**
 * @brief Send a dsam_controller_status message
 * @param chan MAVLink channel to send the message
 * @param struct The MAVLink struct to serialize
 */
static inline void mavlink_msg_dsam_controller_status_send_struct(mavlink_channel_t chan, const mavlink_dsam_controller_status_t* dsam_controller_status)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    mavlink_msg_dsam_controller_status_send(chan, dsam_controller_status->time_boot_ms, dsam_controller_status->state, dsam_controller_status->failsafe_flags, dsam_controller_status->ee_pos_err_m, dsam_controller_status->tick_latency_ms, dsam_controller_status->nmpc_solve_ms, dsam_controller_status->deadline_misses, dsam_controller_status->ekf_rejected_poses, dsam_controller_status->ekf_reanchors, dsam_controller_status->ekf_nis_mean);
#else
    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS, (const char *)dsam_controller_status, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_MIN_LEN, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_CRC);
#endif
}

#if MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN <= MAVLINK_MAX_PAYLOAD_LEN
/*
  This variant of _send() can be used to save stack space by reusing
  memory from the receive buffer.  The caller provides a
  mavlink_message_t which is the size of a full mavlink message. This
  is usually the receive buffer for the channel, and allows a reply to an
  incoming message with minimum stack space usage.
 */
static inline void mavlink_msg_dsam_controller_status_send_buf(mavlink_message_t *msgbuf, mavlink_channel_t chan,  uint32_t time_boot_ms, uint8_t state, uint16_t failsafe_flags, float ee_pos_err_m, float tick_latency_ms, float nmpc_solve_ms, uint16_t deadline_misses, uint16_t ekf_rejected_poses, uint16_t ekf_reanchors, float ekf_nis_mean)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char *buf = (char *)msgbuf;
    _mav_put_uint32_t(buf, 0, time_boot_ms);
    _mav_put_float(buf, 4, ee_pos_err_m);
    _mav_put_float(buf, 8, tick_latency_ms);
    _mav_put_float(buf, 12, nmpc_solve_ms);
    _mav_put_uint16_t(buf, 16, failsafe_flags);
    _mav_put_uint16_t(buf, 18, deadline_misses);
    _mav_put_uint8_t(buf, 20, state);
    _mav_put_uint16_t(buf, 21, ekf_rejected_poses);
    _mav_put_uint16_t(buf, 23, ekf_reanchors);
    _mav_put_float(buf, 25, ekf_nis_mean);

    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS, buf, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_MIN_LEN, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_CRC);
#else
    mavlink_dsam_controller_status_t *packet = (mavlink_dsam_controller_status_t *)msgbuf;
    packet->time_boot_ms = time_boot_ms;
    packet->ee_pos_err_m = ee_pos_err_m;
    packet->tick_latency_ms = tick_latency_ms;
    packet->nmpc_solve_ms = nmpc_solve_ms;
    packet->failsafe_flags = failsafe_flags;
    packet->deadline_misses = deadline_misses;
    packet->state = state;
    packet->ekf_rejected_poses = ekf_rejected_poses;
    packet->ekf_reanchors = ekf_reanchors;
    packet->ekf_nis_mean = ekf_nis_mean;

    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS, (const char *)packet, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_MIN_LEN, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_CRC);
#endif
}
#endif

#endif

// MESSAGE DSAM_CONTROLLER_STATUS UNPACKING


/**
 * @brief Get field time_boot_ms from dsam_controller_status message
 *
 * @return [ms] Companion time since its start, ms.
 */
static inline uint32_t mavlink_msg_dsam_controller_status_get_time_boot_ms(const mavlink_message_t* msg)
{
    return _MAV_RETURN_uint32_t(msg,  0);
}

/**
 * @brief Get field state from dsam_controller_status message
 *
 * @return  State of the companion's flight state machine.
 */
static inline uint8_t mavlink_msg_dsam_controller_status_get_state(const mavlink_message_t* msg)
{
    return _MAV_RETURN_uint8_t(msg,  20);
}

/**
 * @brief Get field failsafe_flags from dsam_controller_status message
 *
 * @return  Active failsafe causes.
 */
static inline uint16_t mavlink_msg_dsam_controller_status_get_failsafe_flags(const mavlink_message_t* msg)
{
    return _MAV_RETURN_uint16_t(msg,  16);
}

/**
 * @brief Get field ee_pos_err_m from dsam_controller_status message
 *
 * @return [m] Norm of the end-effector position error (reference minus estimate), m.
 */
static inline float mavlink_msg_dsam_controller_status_get_ee_pos_err_m(const mavlink_message_t* msg)
{
    return _MAV_RETURN_float(msg,  4);
}

/**
 * @brief Get field tick_latency_ms from dsam_controller_status message
 *
 * @return [ms] Latency of the last control tick (sensor frame in to command out), ms.
 */
static inline float mavlink_msg_dsam_controller_status_get_tick_latency_ms(const mavlink_message_t* msg)
{
    return _MAV_RETURN_float(msg,  8);
}

/**
 * @brief Get field nmpc_solve_ms from dsam_controller_status message
 *
 * @return [ms] Duration of the last NMPC solve, ms.
 */
static inline float mavlink_msg_dsam_controller_status_get_nmpc_solve_ms(const mavlink_message_t* msg)
{
    return _MAV_RETURN_float(msg,  12);
}

/**
 * @brief Get field deadline_misses from dsam_controller_status message
 *
 * @return  Control ticks that missed their deadline since start.
 */
static inline uint16_t mavlink_msg_dsam_controller_status_get_deadline_misses(const mavlink_message_t* msg)
{
    return _MAV_RETURN_uint16_t(msg,  18);
}

/**
 * @brief Get field ekf_rejected_poses from dsam_controller_status message
 *
 * @return  Mocap poses the estimator rejected since start (gated and re-anchored; saturates at 65535).
 */
static inline uint16_t mavlink_msg_dsam_controller_status_get_ekf_rejected_poses(const mavlink_message_t* msg)
{
    return _MAV_RETURN_uint16_t(msg,  21);
}

/**
 * @brief Get field ekf_reanchors from dsam_controller_status message
 *
 * @return  Times the estimator re-anchored on the mocap since start (saturates at 65535).
 */
static inline uint16_t mavlink_msg_dsam_controller_status_get_ekf_reanchors(const mavlink_message_t* msg)
{
    return _MAV_RETURN_uint16_t(msg,  23);
}

/**
 * @brief Get field ekf_nis_mean from dsam_controller_status message
 *
 * @return  Mean normalised innovation squared of the estimator's window of mocap poses (6 when consistent; NaN until the window is full).
 */
static inline float mavlink_msg_dsam_controller_status_get_ekf_nis_mean(const mavlink_message_t* msg)
{
    return _MAV_RETURN_float(msg,  25);
}

/**
 * @brief Decode a dsam_controller_status message into a struct
 *
 * @param msg The message to decode
 * @param dsam_controller_status C-struct to decode the message contents into
 */
static inline void mavlink_msg_dsam_controller_status_decode(const mavlink_message_t* msg, mavlink_dsam_controller_status_t* dsam_controller_status)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    dsam_controller_status->time_boot_ms = mavlink_msg_dsam_controller_status_get_time_boot_ms(msg);
    dsam_controller_status->ee_pos_err_m = mavlink_msg_dsam_controller_status_get_ee_pos_err_m(msg);
    dsam_controller_status->tick_latency_ms = mavlink_msg_dsam_controller_status_get_tick_latency_ms(msg);
    dsam_controller_status->nmpc_solve_ms = mavlink_msg_dsam_controller_status_get_nmpc_solve_ms(msg);
    dsam_controller_status->failsafe_flags = mavlink_msg_dsam_controller_status_get_failsafe_flags(msg);
    dsam_controller_status->deadline_misses = mavlink_msg_dsam_controller_status_get_deadline_misses(msg);
    dsam_controller_status->state = mavlink_msg_dsam_controller_status_get_state(msg);
    dsam_controller_status->ekf_rejected_poses = mavlink_msg_dsam_controller_status_get_ekf_rejected_poses(msg);
    dsam_controller_status->ekf_reanchors = mavlink_msg_dsam_controller_status_get_ekf_reanchors(msg);
    dsam_controller_status->ekf_nis_mean = mavlink_msg_dsam_controller_status_get_ekf_nis_mean(msg);
#else
        uint8_t len = msg->len < MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN? msg->len : MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN;
        memset(dsam_controller_status, 0, MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_LEN);
    memcpy(dsam_controller_status, _MAV_PAYLOAD(msg), len);
#endif
}
