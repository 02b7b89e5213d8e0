#pragma once
// MESSAGE DSAM_ROTOR_SPEED_CMD PACKING

#include <stdint.h>

#define MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD 28400


typedef struct __mavlink_dsam_rotor_speed_cmd_t {
 uint32_t sample_time_us; /*< [us] sample_time_us of the DSAM_SENSOR frame this command was computed from (flight controller clock, microseconds since its boot, wraps at 2^32). Identifies the command's control tick; the flight controller uses it to measure latency and the lockstep SITL to match command and step.*/
 uint16_t rotor_speed_cmd_decirad_s[4]; /*< [drad/s] Commanded rotor speeds, rotors 1..4, in units of 0.1 rad/s (value = round(10 * omega_rad_s)); 0 = stopped. The unit "drad/s" (0.1 rad/s) is not in MAVLink's strict unit list, which has no 0.1 rad/s unit; see the note at the top of dsam.xml.*/
 uint8_t target_system; /*<  System ID of the flight controller.*/
 uint8_t target_component; /*<  Component ID of the flight controller.*/
} mavlink_dsam_rotor_speed_cmd_t;

#define MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN 14
#define MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_MIN_LEN 14
#define MAVLINK_MSG_ID_28400_LEN 14
#define MAVLINK_MSG_ID_28400_MIN_LEN 14

#define MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_CRC 225
#define MAVLINK_MSG_ID_28400_CRC 225

#define MAVLINK_MSG_DSAM_ROTOR_SPEED_CMD_FIELD_ROTOR_SPEED_CMD_DECIRAD_S_LEN 4

#if MAVLINK_COMMAND_24BIT
#define MAVLINK_MESSAGE_INFO_DSAM_ROTOR_SPEED_CMD { \
    28400, \
    "DSAM_ROTOR_SPEED_CMD", \
    4, \
    {  { "target_system", NULL, MAVLINK_TYPE_UINT8_T, 0, 12, offsetof(mavlink_dsam_rotor_speed_cmd_t, target_system) }, \
         { "target_component", NULL, MAVLINK_TYPE_UINT8_T, 0, 13, offsetof(mavlink_dsam_rotor_speed_cmd_t, target_component) }, \
         { "sample_time_us", NULL, MAVLINK_TYPE_UINT32_T, 0, 0, offsetof(mavlink_dsam_rotor_speed_cmd_t, sample_time_us) }, \
         { "rotor_speed_cmd_decirad_s", NULL, MAVLINK_TYPE_UINT16_T, 4, 4, offsetof(mavlink_dsam_rotor_speed_cmd_t, rotor_speed_cmd_decirad_s) }, \
         } \
}
#else
#define MAVLINK_MESSAGE_INFO_DSAM_ROTOR_SPEED_CMD { \
    "DSAM_ROTOR_SPEED_CMD", \
    4, \
    {  { "target_system", NULL, MAVLINK_TYPE_UINT8_T, 0, 12, offsetof(mavlink_dsam_rotor_speed_cmd_t, target_system) }, \
         { "target_component", NULL, MAVLINK_TYPE_UINT8_T, 0, 13, offsetof(mavlink_dsam_rotor_speed_cmd_t, target_component) }, \
         { "sample_time_us", NULL, MAVLINK_TYPE_UINT32_T, 0, 0, offsetof(mavlink_dsam_rotor_speed_cmd_t, sample_time_us) }, \
         { "rotor_speed_cmd_decirad_s", NULL, MAVLINK_TYPE_UINT16_T, 4, 4, offsetof(mavlink_dsam_rotor_speed_cmd_t, rotor_speed_cmd_decirad_s) }, \
         } \
}
#endif

/**
 * @brief Pack a dsam_rotor_speed_cmd message
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param msg The MAVLink message to compress the data into
 *
 * @param target_system  System ID of the flight controller.
 * @param target_component  Component ID of the flight controller.
 * @param sample_time_us [us] sample_time_us of the DSAM_SENSOR frame this command was computed from (flight controller clock, microseconds since its boot, wraps at 2^32). Identifies the command's control tick; the flight controller uses it to measure latency and the lockstep SITL to match command and step.
 * @param rotor_speed_cmd_decirad_s [drad/s] Commanded rotor speeds, rotors 1..4, in units of 0.1 rad/s (value = round(10 * omega_rad_s)); 0 = stopped. The unit "drad/s" (0.1 rad/s) is not in MAVLink's strict unit list, which has no 0.1 rad/s unit; see the note at the top of dsam.xml.
 * @return length of the message in bytes (excluding serial stream start sign)
 */
static inline uint16_t mavlink_msg_dsam_rotor_speed_cmd_pack(uint8_t system_id, uint8_t component_id, mavlink_message_t* msg,
                               uint8_t target_system, uint8_t target_component, uint32_t sample_time_us, const uint16_t *rotor_speed_cmd_decirad_s)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char buf[MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN];
    _mav_put_uint32_t(buf, 0, sample_time_us);
    _mav_put_uint8_t(buf, 12, target_system);
    _mav_put_uint8_t(buf, 13, target_component);
    _mav_put_uint16_t_array(buf, 4, rotor_speed_cmd_decirad_s, 4);
        memcpy(_MAV_PAYLOAD_NON_CONST(msg), buf, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN);
#else
    mavlink_dsam_rotor_speed_cmd_t packet;
    packet.sample_time_us = sample_time_us;
    packet.target_system = target_system;
    packet.target_component = target_component;
    mav_array_memcpy(packet.rotor_speed_cmd_decirad_s, rotor_speed_cmd_decirad_s, sizeof(uint16_t)*4);
        memcpy(_MAV_PAYLOAD_NON_CONST(msg), &packet, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN);
#endif

    msg->msgid = MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD;
    return mavlink_finalize_message(msg, system_id, component_id, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_MIN_LEN, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_CRC);
}

/**
 * @brief Pack a dsam_rotor_speed_cmd message
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param status MAVLink status structure
 * @param msg The MAVLink message to compress the data into
 *
 * @param target_system  System ID of the flight controller.
 * @param target_component  Component ID of the flight controller.
 * @param sample_time_us [us] sample_time_us of the DSAM_SENSOR frame this command was computed from (flight controller clock, microseconds since its boot, wraps at 2^32). Identifies the command's control tick; the flight controller uses it to measure latency and the lockstep SITL to match command and step.
 * @param rotor_speed_cmd_decirad_s [drad/s] Commanded rotor speeds, rotors 1..4, in units of 0.1 rad/s (value = round(10 * omega_rad_s)); 0 = stopped. The unit "drad/s" (0.1 rad/s) is not in MAVLink's strict unit list, which has no 0.1 rad/s unit; see the note at the top of dsam.xml.
 * @return length of the message in bytes (excluding serial stream start sign)
 */
static inline uint16_t mavlink_msg_dsam_rotor_speed_cmd_pack_status(uint8_t system_id, uint8_t component_id, mavlink_status_t *_status, mavlink_message_t* msg,
                               uint8_t target_system, uint8_t target_component, uint32_t sample_time_us, const uint16_t *rotor_speed_cmd_decirad_s)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char buf[MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN];
    _mav_put_uint32_t(buf, 0, sample_time_us);
    _mav_put_uint8_t(buf, 12, target_system);
    _mav_put_uint8_t(buf, 13, target_component);
    _mav_put_uint16_t_array(buf, 4, rotor_speed_cmd_decirad_s, 4);
        memcpy(_MAV_PAYLOAD_NON_CONST(msg), buf, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN);
#else
    mavlink_dsam_rotor_speed_cmd_t packet;
    packet.sample_time_us = sample_time_us;
    packet.target_system = target_system;
    packet.target_component = target_component;
    mav_array_memcpy(packet.rotor_speed_cmd_decirad_s, rotor_speed_cmd_decirad_s, sizeof(uint16_t)*4);
        memcpy(_MAV_PAYLOAD_NON_CONST(msg), &packet, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN);
#endif

    msg->msgid = MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD;
#if MAVLINK_CRC_EXTRA
    return mavlink_finalize_message_buffer(msg, system_id, component_id, _status, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_MIN_LEN, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_CRC);
#else
    return mavlink_finalize_message_buffer(msg, system_id, component_id, _status, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_MIN_LEN, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN);
#endif
}

/**
 * @brief Pack a dsam_rotor_speed_cmd message on a channel
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param chan The MAVLink channel this message will be sent over
 * @param msg The MAVLink message to compress the data into
 * @param target_system  System ID of the flight controller.
 * @param target_component  Component ID of the flight controller.
 * @param sample_time_us [us] sample_time_us of the DSAM_SENSOR frame this command was computed from (flight controller clock, microseconds since its boot, wraps at 2^32). Identifies the command's control tick; the flight controller uses it to measure latency and the lockstep SITL to match command and step.
 * @param rotor_speed_cmd_decirad_s [drad/s] Commanded rotor speeds, rotors 1..4, in units of 0.1 rad/s (value = round(10 * omega_rad_s)); 0 = stopped. The unit "drad/s" (0.1 rad/s) is not in MAVLink's strict unit list, which has no 0.1 rad/s unit; see the note at the top of dsam.xml.
 * @return length of the message in bytes (excluding serial stream start sign)
 */
static inline uint16_t mavlink_msg_dsam_rotor_speed_cmd_pack_chan(uint8_t system_id, uint8_t component_id, uint8_t chan,
                               mavlink_message_t* msg,
                                   uint8_t target_system,uint8_t target_component,uint32_t sample_time_us,const uint16_t *rotor_speed_cmd_decirad_s)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char buf[MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN];
    _mav_put_uint32_t(buf, 0, sample_time_us);
    _mav_put_uint8_t(buf, 12, target_system);
    _mav_put_uint8_t(buf, 13, target_component);
    _mav_put_uint16_t_array(buf, 4, rotor_speed_cmd_decirad_s, 4);
        memcpy(_MAV_PAYLOAD_NON_CONST(msg), buf, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN);
#else
    mavlink_dsam_rotor_speed_cmd_t packet;
    packet.sample_time_us = sample_time_us;
    packet.target_system = target_system;
    packet.target_component = target_component;
    mav_array_memcpy(packet.rotor_speed_cmd_decirad_s, rotor_speed_cmd_decirad_s, sizeof(uint16_t)*4);
        memcpy(_MAV_PAYLOAD_NON_CONST(msg), &packet, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN);
#endif

    msg->msgid = MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD;
    return mavlink_finalize_message_chan(msg, system_id, component_id, chan, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_MIN_LEN, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_CRC);
}

/**
 * @brief Encode a dsam_rotor_speed_cmd struct
 *
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param msg The MAVLink message to compress the data into
 * @param dsam_rotor_speed_cmd C-struct to read the message contents from
 */
static inline uint16_t mavlink_msg_dsam_rotor_speed_cmd_encode(uint8_t system_id, uint8_t component_id, mavlink_message_t* msg, const mavlink_dsam_rotor_speed_cmd_t* dsam_rotor_speed_cmd)
{
    return mavlink_msg_dsam_rotor_speed_cmd_pack(system_id, component_id, msg, dsam_rotor_speed_cmd->target_system, dsam_rotor_speed_cmd->target_component, dsam_rotor_speed_cmd->sample_time_us, dsam_rotor_speed_cmd->rotor_speed_cmd_decirad_s);
}

/**
 * @brief Encode a dsam_rotor_speed_cmd struct on a channel
 *
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param chan The MAVLink channel this message will be sent over
 * @param msg The MAVLink message to compress the data into
 * @param dsam_rotor_speed_cmd C-struct to read the message contents from
 */
static inline uint16_t mavlink_msg_dsam_rotor_speed_cmd_encode_chan(uint8_t system_id, uint8_t component_id, uint8_t chan, mavlink_message_t* msg, const mavlink_dsam_rotor_speed_cmd_t* dsam_rotor_speed_cmd)
{
    return mavlink_msg_dsam_rotor_speed_cmd_pack_chan(system_id, component_id, chan, msg, dsam_rotor_speed_cmd->target_system, dsam_rotor_speed_cmd->target_component, dsam_rotor_speed_cmd->sample_time_us, dsam_rotor_speed_cmd->rotor_speed_cmd_decirad_s);
}

/**
 * @brief Encode a dsam_rotor_speed_cmd struct with provided status structure
 *
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param status MAVLink status structure
 * @param msg The MAVLink message to compress the data into
 * @param dsam_rotor_speed_cmd C-struct to read the message contents from
 */
static inline uint16_t mavlink_msg_dsam_rotor_speed_cmd_encode_status(uint8_t system_id, uint8_t component_id, mavlink_status_t* _status, mavlink_message_t* msg, const mavlink_dsam_rotor_speed_cmd_t* dsam_rotor_speed_cmd)
{
    return mavlink_msg_dsam_rotor_speed_cmd_pack_status(system_id, component_id, _status, msg,  dsam_rotor_speed_cmd->target_system, dsam_rotor_speed_cmd->target_component, dsam_rotor_speed_cmd->sample_time_us, dsam_rotor_speed_cmd->rotor_speed_cmd_decirad_s);
}

/**
 * @brief Send a dsam_rotor_speed_cmd message
 * @param chan MAVLink channel to send the message
 *
 * @param target_system  System ID of the flight controller.
 * @param target_component  Component ID of the flight controller.
 * @param sample_time_us [us] sample_time_us of the DSAM_SENSOR frame this command was computed from (flight controller clock, microseconds since its boot, wraps at 2^32). Identifies the command's control tick; the flight controller uses it to measure latency and the lockstep SITL to match command and step.
 * @param rotor_speed_cmd_decirad_s [drad/s] Commanded rotor speeds, rotors 1..4, in units of 0.1 rad/s (value = round(10 * omega_rad_s)); 0 = stopped. The unit "drad/s" (0.1 rad/s) is not in MAVLink's strict unit list, which has no 0.1 rad/s unit; see the note at the top of dsam.xml.
 */
#ifdef MAVLINK_USE_CONVENIENCE_FUNCTIONS

static inline void mavlink_msg_dsam_rotor_speed_cmd_send(mavlink_channel_t chan, uint8_t target_system, uint8_t target_component, uint32_t sample_time_us, const uint16_t *rotor_speed_cmd_decirad_s)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char buf[MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN];
    _mav_put_uint32_t(buf, 0, sample_time_us);
    _mav_put_uint8_t(buf, 12, target_system);
    _mav_put_uint8_t(buf, 13, target_component);
    _mav_put_uint16_t_array(buf, 4, rotor_speed_cmd_decirad_s, 4);
    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD, buf, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_MIN_LEN, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_CRC);
#else
    mavlink_dsam_rotor_speed_cmd_t packet;
    packet.sample_time_us = sample_time_us;
    packet.target_system = target_system;
    packet.target_component = target_component;
    mav_array_memcpy(packet.rotor_speed_cmd_decirad_s, rotor_speed_cmd_decirad_s, sizeof(uint16_t)*4);
    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD, (const char *)&packet, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_MIN_LEN, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_CRC);
#endif
}

/**
 * @brief Send a dsam_rotor_speed_cmd message
 * @param chan MAVLink channel to send the message
 * @param struct The MAVLink struct to serialize
 */
static inline void mavlink_msg_dsam_rotor_speed_cmd_send_struct(mavlink_channel_t chan, const mavlink_dsam_rotor_speed_cmd_t* dsam_rotor_speed_cmd)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    mavlink_msg_dsam_rotor_speed_cmd_send(chan, dsam_rotor_speed_cmd->target_system, dsam_rotor_speed_cmd->target_component, dsam_rotor_speed_cmd->sample_time_us, dsam_rotor_speed_cmd->rotor_speed_cmd_decirad_s);
#else
    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD, (const char *)dsam_rotor_speed_cmd, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_MIN_LEN, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_CRC);
#endif
}

#if MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN <= MAVLINK_MAX_PAYLOAD_LEN
/*
  This variant of _send() can be used to save stack space by reusing
  memory from the receive buffer.  The caller provides a
  mavlink_message_t which is the size of a full mavlink message. This
  is usually the receive buffer for the channel, and allows a reply to an
  incoming message with minimum stack space usage.
 */
static inline void mavlink_msg_dsam_rotor_speed_cmd_send_buf(mavlink_message_t *msgbuf, mavlink_channel_t chan,  uint8_t target_system, uint8_t target_component, uint32_t sample_time_us, const uint16_t *rotor_speed_cmd_decirad_s)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char *buf = (char *)msgbuf;
    _mav_put_uint32_t(buf, 0, sample_time_us);
    _mav_put_uint8_t(buf, 12, target_system);
    _mav_put_uint8_t(buf, 13, target_component);
    _mav_put_uint16_t_array(buf, 4, rotor_speed_cmd_decirad_s, 4);
    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD, buf, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_MIN_LEN, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_CRC);
#else
    mavlink_dsam_rotor_speed_cmd_t *packet = (mavlink_dsam_rotor_speed_cmd_t *)msgbuf;
    packet->sample_time_us = sample_time_us;
    packet->target_system = target_system;
    packet->target_component = target_component;
    mav_array_memcpy(packet->rotor_speed_cmd_decirad_s, rotor_speed_cmd_decirad_s, sizeof(uint16_t)*4);
    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD, (const char *)packet, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_MIN_LEN, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_CRC);
#endif
}
#endif

#endif

// MESSAGE DSAM_ROTOR_SPEED_CMD UNPACKING


/**
 * @brief Get field target_system from dsam_rotor_speed_cmd message
 *
 * @return  System ID of the flight controller.
 */
static inline uint8_t mavlink_msg_dsam_rotor_speed_cmd_get_target_system(const mavlink_message_t* msg)
{
    return _MAV_RETURN_uint8_t(msg,  12);
}

/**
 * @brief Get field target_component from dsam_rotor_speed_cmd message
 *
 * @return  Component ID of the flight controller.
 */
static inline uint8_t mavlink_msg_dsam_rotor_speed_cmd_get_target_component(const mavlink_message_t* msg)
{
    return _MAV_RETURN_uint8_t(msg,  13);
}

/**
 * @brief Get field sample_time_us from dsam_rotor_speed_cmd message
 *
 * @return [us] sample_time_us of the DSAM_SENSOR frame this command was computed from (flight controller clock, microseconds since its boot, wraps at 2^32). Identifies the command's control tick; the flight controller uses it to measure latency and the lockstep SITL to match command and step.
 */
static inline uint32_t mavlink_msg_dsam_rotor_speed_cmd_get_sample_time_us(const mavlink_message_t* msg)
{
    return _MAV_RETURN_uint32_t(msg,  0);
}

/**
 * @brief Get field rotor_speed_cmd_decirad_s from dsam_rotor_speed_cmd message
 *
 * @return [drad/s] Commanded rotor speeds, rotors 1..4, in units of 0.1 rad/s (value = round(10 * omega_rad_s)); 0 = stopped. The unit "drad/s" (0.1 rad/s) is not in MAVLink's strict unit list, which has no 0.1 rad/s unit; see the note at the top of dsam.xml.
 */
static inline uint16_t mavlink_msg_dsam_rotor_speed_cmd_get_rotor_speed_cmd_decirad_s(const mavlink_message_t* msg, uint16_t *rotor_speed_cmd_decirad_s)
{
    return _MAV_RETURN_uint16_t_array(msg, rotor_speed_cmd_decirad_s, 4,  4);
}

/**
 * @brief Decode a dsam_rotor_speed_cmd message into a struct
 *
 * @param msg The message to decode
 * @param dsam_rotor_speed_cmd C-struct to decode the message contents into
 */
static inline void mavlink_msg_dsam_rotor_speed_cmd_decode(const mavlink_message_t* msg, mavlink_dsam_rotor_speed_cmd_t* dsam_rotor_speed_cmd)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    dsam_rotor_speed_cmd->sample_time_us = mavlink_msg_dsam_rotor_speed_cmd_get_sample_time_us(msg);
    mavlink_msg_dsam_rotor_speed_cmd_get_rotor_speed_cmd_decirad_s(msg, dsam_rotor_speed_cmd->rotor_speed_cmd_decirad_s);
    dsam_rotor_speed_cmd->target_system = mavlink_msg_dsam_rotor_speed_cmd_get_target_system(msg);
    dsam_rotor_speed_cmd->target_component = mavlink_msg_dsam_rotor_speed_cmd_get_target_component(msg);
#else
        uint8_t len = msg->len < MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN? msg->len : MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN;
        memset(dsam_rotor_speed_cmd, 0, MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_LEN);
    memcpy(dsam_rotor_speed_cmd, _MAV_PAYLOAD(msg), len);
#endif
}
