#pragma once
// MESSAGE DSAM_JOINT_POSITION_CMD PACKING

#include <stdint.h>

#define MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD 28401


typedef struct __mavlink_dsam_joint_position_cmd_t {
 uint32_t sample_time_us; /*< [us] sample_time_us of the DSAM_SENSOR frame this command was computed from (flight controller clock, microseconds since its boot, wraps at 2^32).*/
 float joint_pos_cmd_rad[2]; /*< [rad] Commanded joint angles [eta1, eta2] in rad.*/
 uint8_t target_system; /*<  System ID of the flight controller.*/
 uint8_t target_component; /*<  Component ID of the flight controller.*/
} mavlink_dsam_joint_position_cmd_t;

#define MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN 14
#define MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_MIN_LEN 14
#define MAVLINK_MSG_ID_28401_LEN 14
#define MAVLINK_MSG_ID_28401_MIN_LEN 14

#define MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_CRC 210
#define MAVLINK_MSG_ID_28401_CRC 210

#define MAVLINK_MSG_DSAM_JOINT_POSITION_CMD_FIELD_JOINT_POS_CMD_RAD_LEN 2

#if MAVLINK_COMMAND_24BIT
#define MAVLINK_MESSAGE_INFO_DSAM_JOINT_POSITION_CMD { \
    28401, \
    "DSAM_JOINT_POSITION_CMD", \
    4, \
    {  { "target_system", NULL, MAVLINK_TYPE_UINT8_T, 0, 12, offsetof(mavlink_dsam_joint_position_cmd_t, target_system) }, \
         { "target_component", NULL, MAVLINK_TYPE_UINT8_T, 0, 13, offsetof(mavlink_dsam_joint_position_cmd_t, target_component) }, \
         { "sample_time_us", NULL, MAVLINK_TYPE_UINT32_T, 0, 0, offsetof(mavlink_dsam_joint_position_cmd_t, sample_time_us) }, \
         { "joint_pos_cmd_rad", NULL, MAVLINK_TYPE_FLOAT, 2, 4, offsetof(mavlink_dsam_joint_position_cmd_t, joint_pos_cmd_rad) }, \
         } \
}
#else
#define MAVLINK_MESSAGE_INFO_DSAM_JOINT_POSITION_CMD { \
    "DSAM_JOINT_POSITION_CMD", \
    4, \
    {  { "target_system", NULL, MAVLINK_TYPE_UINT8_T, 0, 12, offsetof(mavlink_dsam_joint_position_cmd_t, target_system) }, \
         { "target_component", NULL, MAVLINK_TYPE_UINT8_T, 0, 13, offsetof(mavlink_dsam_joint_position_cmd_t, target_component) }, \
         { "sample_time_us", NULL, MAVLINK_TYPE_UINT32_T, 0, 0, offsetof(mavlink_dsam_joint_position_cmd_t, sample_time_us) }, \
         { "joint_pos_cmd_rad", NULL, MAVLINK_TYPE_FLOAT, 2, 4, offsetof(mavlink_dsam_joint_position_cmd_t, joint_pos_cmd_rad) }, \
         } \
}
#endif

/**
 * @brief Pack a dsam_joint_position_cmd message
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param msg The MAVLink message to compress the data into
 *
 * @param target_system  System ID of the flight controller.
 * @param target_component  Component ID of the flight controller.
 * @param sample_time_us [us] sample_time_us of the DSAM_SENSOR frame this command was computed from (flight controller clock, microseconds since its boot, wraps at 2^32).
 * @param joint_pos_cmd_rad [rad] Commanded joint angles [eta1, eta2] in rad.
 * @return length of the message in bytes (excluding serial stream start sign)
 */
static inline uint16_t mavlink_msg_dsam_joint_position_cmd_pack(uint8_t system_id, uint8_t component_id, mavlink_message_t* msg,
                               uint8_t target_system, uint8_t target_component, uint32_t sample_time_us, const float *joint_pos_cmd_rad)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char buf[MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN];
    _mav_put_uint32_t(buf, 0, sample_time_us);
    _mav_put_uint8_t(buf, 12, target_system);
    _mav_put_uint8_t(buf, 13, target_component);
    _mav_put_float_array(buf, 4, joint_pos_cmd_rad, 2);
        memcpy(_MAV_PAYLOAD_NON_CONST(msg), buf, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN);
#else
    mavlink_dsam_joint_position_cmd_t packet;
    packet.sample_time_us = sample_time_us;
    packet.target_system = target_system;
    packet.target_component = target_component;
    mav_array_memcpy(packet.joint_pos_cmd_rad, joint_pos_cmd_rad, sizeof(float)*2);
        memcpy(_MAV_PAYLOAD_NON_CONST(msg), &packet, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN);
#endif

    msg->msgid = MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD;
    return mavlink_finalize_message(msg, system_id, component_id, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_MIN_LEN, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_CRC);
}

/**
 * @brief Pack a dsam_joint_position_cmd message
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param status MAVLink status structure
 * @param msg The MAVLink message to compress the data into
 *
 * @param target_system  System ID of the flight controller.
 * @param target_component  Component ID of the flight controller.
 * @param sample_time_us [us] sample_time_us of the DSAM_SENSOR frame this command was computed from (flight controller clock, microseconds since its boot, wraps at 2^32).
 * @param joint_pos_cmd_rad [rad] Commanded joint angles [eta1, eta2] in rad.
 * @return length of the message in bytes (excluding serial stream start sign)
 */
static inline uint16_t mavlink_msg_dsam_joint_position_cmd_pack_status(uint8_t system_id, uint8_t component_id, mavlink_status_t *_status, mavlink_message_t* msg,
                               uint8_t target_system, uint8_t target_component, uint32_t sample_time_us, const float *joint_pos_cmd_rad)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char buf[MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN];
    _mav_put_uint32_t(buf, 0, sample_time_us);
    _mav_put_uint8_t(buf, 12, target_system);
    _mav_put_uint8_t(buf, 13, target_component);
    _mav_put_float_array(buf, 4, joint_pos_cmd_rad, 2);
        memcpy(_MAV_PAYLOAD_NON_CONST(msg), buf, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN);
#else
    mavlink_dsam_joint_position_cmd_t packet;
    packet.sample_time_us = sample_time_us;
    packet.target_system = target_system;
    packet.target_component = target_component;
    mav_array_memcpy(packet.joint_pos_cmd_rad, joint_pos_cmd_rad, sizeof(float)*2);
        memcpy(_MAV_PAYLOAD_NON_CONST(msg), &packet, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN);
#endif

    msg->msgid = MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD;
#if MAVLINK_CRC_EXTRA
    return mavlink_finalize_message_buffer(msg, system_id, component_id, _status, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_MIN_LEN, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_CRC);
#else
    return mavlink_finalize_message_buffer(msg, system_id, component_id, _status, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_MIN_LEN, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN);
#endif
}

/**
 * @brief Pack a dsam_joint_position_cmd message on a channel
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param chan The MAVLink channel this message will be sent over
 * @param msg The MAVLink message to compress the data into
 * @param target_system  System ID of the flight controller.
 * @param target_component  Component ID of the flight controller.
 * @param sample_time_us [us] sample_time_us of the DSAM_SENSOR frame this command was computed from (flight controller clock, microseconds since its boot, wraps at 2^32).
 * @param joint_pos_cmd_rad [rad] Commanded joint angles [eta1, eta2] in rad.
 * @return length of the message in bytes (excluding serial stream start sign)
 */
static inline uint16_t mavlink_msg_dsam_joint_position_cmd_pack_chan(uint8_t system_id, uint8_t component_id, uint8_t chan,
                               mavlink_message_t* msg,
                                   uint8_t target_system,uint8_t target_component,uint32_t sample_time_us,const float *joint_pos_cmd_rad)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char buf[MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN];
    _mav_put_uint32_t(buf, 0, sample_time_us);
    _mav_put_uint8_t(buf, 12, target_system);
    _mav_put_uint8_t(buf, 13, target_component);
    _mav_put_float_array(buf, 4, joint_pos_cmd_rad, 2);
        memcpy(_MAV_PAYLOAD_NON_CONST(msg), buf, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN);
#else
    mavlink_dsam_joint_position_cmd_t packet;
    packet.sample_time_us = sample_time_us;
    packet.target_system = target_system;
    packet.target_component = target_component;
    mav_array_memcpy(packet.joint_pos_cmd_rad, joint_pos_cmd_rad, sizeof(float)*2);
        memcpy(_MAV_PAYLOAD_NON_CONST(msg), &packet, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN);
#endif

    msg->msgid = MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD;
    return mavlink_finalize_message_chan(msg, system_id, component_id, chan, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_MIN_LEN, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_CRC);
}

/**
 * @brief Encode a dsam_joint_position_cmd struct
 *
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param msg The MAVLink message to compress the data into
 * @param dsam_joint_position_cmd C-struct to read the message contents from
 */
static inline uint16_t mavlink_msg_dsam_joint_position_cmd_encode(uint8_t system_id, uint8_t component_id, mavlink_message_t* msg, const mavlink_dsam_joint_position_cmd_t* dsam_joint_position_cmd)
{
    return mavlink_msg_dsam_joint_position_cmd_pack(system_id, component_id, msg, dsam_joint_position_cmd->target_system, dsam_joint_position_cmd->target_component, dsam_joint_position_cmd->sample_time_us, dsam_joint_position_cmd->joint_pos_cmd_rad);
}

/**
 * @brief Encode a dsam_joint_position_cmd struct on a channel
 *
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param chan The MAVLink channel this message will be sent over
 * @param msg The MAVLink message to compress the data into
 * @param dsam_joint_position_cmd C-struct to read the message contents from
 */
static inline uint16_t mavlink_msg_dsam_joint_position_cmd_encode_chan(uint8_t system_id, uint8_t component_id, uint8_t chan, mavlink_message_t* msg, const mavlink_dsam_joint_position_cmd_t* dsam_joint_position_cmd)
{
    return mavlink_msg_dsam_joint_position_cmd_pack_chan(system_id, component_id, chan, msg, dsam_joint_position_cmd->target_system, dsam_joint_position_cmd->target_component, dsam_joint_position_cmd->sample_time_us, dsam_joint_position_cmd->joint_pos_cmd_rad);
}

/**
 * @brief Encode a dsam_joint_position_cmd struct with provided status structure
 *
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param status MAVLink status structure
 * @param msg The MAVLink message to compress the data into
 * @param dsam_joint_position_cmd C-struct to read the message contents from
 */
static inline uint16_t mavlink_msg_dsam_joint_position_cmd_encode_status(uint8_t system_id, uint8_t component_id, mavlink_status_t* _status, mavlink_message_t* msg, const mavlink_dsam_joint_position_cmd_t* dsam_joint_position_cmd)
{
    return mavlink_msg_dsam_joint_position_cmd_pack_status(system_id, component_id, _status, msg,  dsam_joint_position_cmd->target_system, dsam_joint_position_cmd->target_component, dsam_joint_position_cmd->sample_time_us, dsam_joint_position_cmd->joint_pos_cmd_rad);
}

/**
 * @brief Send a dsam_joint_position_cmd message
 * @param chan MAVLink channel to send the message
 *
 * @param target_system  System ID of the flight controller.
 * @param target_component  Component ID of the flight controller.
 * @param sample_time_us [us] sample_time_us of the DSAM_SENSOR frame this command was computed from (flight controller clock, microseconds since its boot, wraps at 2^32).
 * @param joint_pos_cmd_rad [rad] Commanded joint angles [eta1, eta2] in rad.
 */
#ifdef MAVLINK_USE_CONVENIENCE_FUNCTIONS

static inline void mavlink_msg_dsam_joint_position_cmd_send(mavlink_channel_t chan, uint8_t target_system, uint8_t target_component, uint32_t sample_time_us, const float *joint_pos_cmd_rad)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char buf[MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN];
    _mav_put_uint32_t(buf, 0, sample_time_us);
    _mav_put_uint8_t(buf, 12, target_system);
    _mav_put_uint8_t(buf, 13, target_component);
    _mav_put_float_array(buf, 4, joint_pos_cmd_rad, 2);
    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD, buf, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_MIN_LEN, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_CRC);
#else
    mavlink_dsam_joint_position_cmd_t packet;
    packet.sample_time_us = sample_time_us;
    packet.target_system = target_system;
    packet.target_component = target_component;
    mav_array_memcpy(packet.joint_pos_cmd_rad, joint_pos_cmd_rad, sizeof(float)*2);
    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD, (const char *)&packet, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_MIN_LEN, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_CRC);
#endif
}

/**
 * @brief Send a dsam_joint_position_cmd message
 * @param chan MAVLink channel to send the message
 * @param struct The MAVLink struct to serialize
 */
static inline void mavlink_msg_dsam_joint_position_cmd_send_struct(mavlink_channel_t chan, const mavlink_dsam_joint_position_cmd_t* dsam_joint_position_cmd)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    mavlink_msg_dsam_joint_position_cmd_send(chan, dsam_joint_position_cmd->target_system, dsam_joint_position_cmd->target_component, dsam_joint_position_cmd->sample_time_us, dsam_joint_position_cmd->joint_pos_cmd_rad);
#else
    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD, (const char *)dsam_joint_position_cmd, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_MIN_LEN, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_CRC);
#endif
}

#if MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN <= MAVLINK_MAX_PAYLOAD_LEN
/*
  This variant of _send() can be used to save stack space by reusing
  memory from the receive buffer.  The caller provides a
  mavlink_message_t which is the size of a full mavlink message. This
  is usually the receive buffer for the channel, and allows a reply to an
  incoming message with minimum stack space usage.
 */
static inline void mavlink_msg_dsam_joint_position_cmd_send_buf(mavlink_message_t *msgbuf, mavlink_channel_t chan,  uint8_t target_system, uint8_t target_component, uint32_t sample_time_us, const float *joint_pos_cmd_rad)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char *buf = (char *)msgbuf;
    _mav_put_uint32_t(buf, 0, sample_time_us);
    _mav_put_uint8_t(buf, 12, target_system);
    _mav_put_uint8_t(buf, 13, target_component);
    _mav_put_float_array(buf, 4, joint_pos_cmd_rad, 2);
    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD, buf, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_MIN_LEN, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_CRC);
#else
    mavlink_dsam_joint_position_cmd_t *packet = (mavlink_dsam_joint_position_cmd_t *)msgbuf;
    packet->sample_time_us = sample_time_us;
    packet->target_system = target_system;
    packet->target_component = target_component;
    mav_array_memcpy(packet->joint_pos_cmd_rad, joint_pos_cmd_rad, sizeof(float)*2);
    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD, (const char *)packet, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_MIN_LEN, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_CRC);
#endif
}
#endif

#endif

// MESSAGE DSAM_JOINT_POSITION_CMD UNPACKING


/**
 * @brief Get field target_system from dsam_joint_position_cmd message
 *
 * @return  System ID of the flight controller.
 */
static inline uint8_t mavlink_msg_dsam_joint_position_cmd_get_target_system(const mavlink_message_t* msg)
{
    return _MAV_RETURN_uint8_t(msg,  12);
}

/**
 * @brief Get field target_component from dsam_joint_position_cmd message
 *
 * @return  Component ID of the flight controller.
 */
static inline uint8_t mavlink_msg_dsam_joint_position_cmd_get_target_component(const mavlink_message_t* msg)
{
    return _MAV_RETURN_uint8_t(msg,  13);
}

/**
 * @brief Get field sample_time_us from dsam_joint_position_cmd message
 *
 * @return [us] sample_time_us of the DSAM_SENSOR frame this command was computed from (flight controller clock, microseconds since its boot, wraps at 2^32).
 */
static inline uint32_t mavlink_msg_dsam_joint_position_cmd_get_sample_time_us(const mavlink_message_t* msg)
{
    return _MAV_RETURN_uint32_t(msg,  0);
}

/**
 * @brief Get field joint_pos_cmd_rad from dsam_joint_position_cmd message
 *
 * @return [rad] Commanded joint angles [eta1, eta2] in rad.
 */
static inline uint16_t mavlink_msg_dsam_joint_position_cmd_get_joint_pos_cmd_rad(const mavlink_message_t* msg, float *joint_pos_cmd_rad)
{
    return _MAV_RETURN_float_array(msg, joint_pos_cmd_rad, 2,  4);
}

/**
 * @brief Decode a dsam_joint_position_cmd message into a struct
 *
 * @param msg The message to decode
 * @param dsam_joint_position_cmd C-struct to decode the message contents into
 */
static inline void mavlink_msg_dsam_joint_position_cmd_decode(const mavlink_message_t* msg, mavlink_dsam_joint_position_cmd_t* dsam_joint_position_cmd)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    dsam_joint_position_cmd->sample_time_us = mavlink_msg_dsam_joint_position_cmd_get_sample_time_us(msg);
    mavlink_msg_dsam_joint_position_cmd_get_joint_pos_cmd_rad(msg, dsam_joint_position_cmd->joint_pos_cmd_rad);
    dsam_joint_position_cmd->target_system = mavlink_msg_dsam_joint_position_cmd_get_target_system(msg);
    dsam_joint_position_cmd->target_component = mavlink_msg_dsam_joint_position_cmd_get_target_component(msg);
#else
        uint8_t len = msg->len < MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN? msg->len : MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN;
        memset(dsam_joint_position_cmd, 0, MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_LEN);
    memcpy(dsam_joint_position_cmd, _MAV_PAYLOAD(msg), len);
#endif
}
