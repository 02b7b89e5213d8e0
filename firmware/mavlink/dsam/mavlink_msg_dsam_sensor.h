#pragma once
// MESSAGE DSAM_SENSOR PACKING

#include <stdint.h>

#define MAVLINK_MSG_ID_DSAM_SENSOR 28402


typedef struct __mavlink_dsam_sensor_t {
 uint32_t sample_time_us; /*< [us] Sample time of the IMU measurement, flight controller clock, microseconds since its boot; wraps at 2^32 (71.6 min) and is unwrapped by the receiver.*/
 float gyro_body_rad_s[3]; /*< [rad/s] Angular rate of the base in body frame B (FLU), rad/s.*/
 float specific_force_body_m_s2[3]; /*< [m/s/s] Accelerometer specific force (acceleration minus gravity) in body frame B (FLU), m/s^2; about +9.81 on z at rest.*/
 float joint_angle_rad[2]; /*< [rad] Measured joint angles [eta1, eta2] in rad.*/
 uint16_t rotor_speed_decirad_s[4]; /*< [drad/s] Measured rotor speeds, rotors 1..4, in units of 0.1 rad/s (omega_rad_s = value / 10). The unit "drad/s" (0.1 rad/s) is not in MAVLink's strict unit list, which has no 0.1 rad/s unit; see the note at the top of dsam.xml.*/
 uint8_t status_flags; /*<  Status bits (DSAM_SENSOR_FLAGS).*/
} mavlink_dsam_sensor_t;

#define MAVLINK_MSG_ID_DSAM_SENSOR_LEN 45
#define MAVLINK_MSG_ID_DSAM_SENSOR_MIN_LEN 45
#define MAVLINK_MSG_ID_28402_LEN 45
#define MAVLINK_MSG_ID_28402_MIN_LEN 45

#define MAVLINK_MSG_ID_DSAM_SENSOR_CRC 133
#define MAVLINK_MSG_ID_28402_CRC 133

#define MAVLINK_MSG_DSAM_SENSOR_FIELD_GYRO_BODY_RAD_S_LEN 3
#define MAVLINK_MSG_DSAM_SENSOR_FIELD_SPECIFIC_FORCE_BODY_M_S2_LEN 3
#define MAVLINK_MSG_DSAM_SENSOR_FIELD_JOINT_ANGLE_RAD_LEN 2
#define MAVLINK_MSG_DSAM_SENSOR_FIELD_ROTOR_SPEED_DECIRAD_S_LEN 4

#if MAVLINK_COMMAND_24BIT
#define MAVLINK_MESSAGE_INFO_DSAM_SENSOR { \
    28402, \
    "DSAM_SENSOR", \
    6, \
    {  { "sample_time_us", NULL, MAVLINK_TYPE_UINT32_T, 0, 0, offsetof(mavlink_dsam_sensor_t, sample_time_us) }, \
         { "gyro_body_rad_s", NULL, MAVLINK_TYPE_FLOAT, 3, 4, offsetof(mavlink_dsam_sensor_t, gyro_body_rad_s) }, \
         { "specific_force_body_m_s2", NULL, MAVLINK_TYPE_FLOAT, 3, 16, offsetof(mavlink_dsam_sensor_t, specific_force_body_m_s2) }, \
         { "rotor_speed_decirad_s", NULL, MAVLINK_TYPE_UINT16_T, 4, 36, offsetof(mavlink_dsam_sensor_t, rotor_speed_decirad_s) }, \
         { "joint_angle_rad", NULL, MAVLINK_TYPE_FLOAT, 2, 28, offsetof(mavlink_dsam_sensor_t, joint_angle_rad) }, \
         { "status_flags", NULL, MAVLINK_TYPE_UINT8_T, 0, 44, offsetof(mavlink_dsam_sensor_t, status_flags) }, \
         } \
}
#else
#define MAVLINK_MESSAGE_INFO_DSAM_SENSOR { \
    "DSAM_SENSOR", \
    6, \
    {  { "sample_time_us", NULL, MAVLINK_TYPE_UINT32_T, 0, 0, offsetof(mavlink_dsam_sensor_t, sample_time_us) }, \
         { "gyro_body_rad_s", NULL, MAVLINK_TYPE_FLOAT, 3, 4, offsetof(mavlink_dsam_sensor_t, gyro_body_rad_s) }, \
         { "specific_force_body_m_s2", NULL, MAVLINK_TYPE_FLOAT, 3, 16, offsetof(mavlink_dsam_sensor_t, specific_force_body_m_s2) }, \
         { "rotor_speed_decirad_s", NULL, MAVLINK_TYPE_UINT16_T, 4, 36, offsetof(mavlink_dsam_sensor_t, rotor_speed_decirad_s) }, \
         { "joint_angle_rad", NULL, MAVLINK_TYPE_FLOAT, 2, 28, offsetof(mavlink_dsam_sensor_t, joint_angle_rad) }, \
         { "status_flags", NULL, MAVLINK_TYPE_UINT8_T, 0, 44, offsetof(mavlink_dsam_sensor_t, status_flags) }, \
         } \
}
#endif

/**
 * @brief Pack a dsam_sensor message
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param msg The MAVLink message to compress the data into
 *
 * @param sample_time_us [us] Sample time of the IMU measurement, flight controller clock, microseconds since its boot; wraps at 2^32 (71.6 min) and is unwrapped by the receiver.
 * @param gyro_body_rad_s [rad/s] Angular rate of the base in body frame B (FLU), rad/s.
 * @param specific_force_body_m_s2 [m/s/s] Accelerometer specific force (acceleration minus gravity) in body frame B (FLU), m/s^2; about +9.81 on z at rest.
 * @param rotor_speed_decirad_s [drad/s] Measured rotor speeds, rotors 1..4, in units of 0.1 rad/s (omega_rad_s = value / 10). The unit "drad/s" (0.1 rad/s) is not in MAVLink's strict unit list, which has no 0.1 rad/s unit; see the note at the top of dsam.xml.
 * @param joint_angle_rad [rad] Measured joint angles [eta1, eta2] in rad.
 * @param status_flags  Status bits (DSAM_SENSOR_FLAGS).
 * @return length of the message in bytes (excluding serial stream start sign)
 */
static inline uint16_t mavlink_msg_dsam_sensor_pack(uint8_t system_id, uint8_t component_id, mavlink_message_t* msg,
                               uint32_t sample_time_us, const float *gyro_body_rad_s, const float *specific_force_body_m_s2, const uint16_t *rotor_speed_decirad_s, const float *joint_angle_rad, uint8_t status_flags)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char buf[MAVLINK_MSG_ID_DSAM_SENSOR_LEN];
    _mav_put_uint32_t(buf, 0, sample_time_us);
    _mav_put_uint8_t(buf, 44, status_flags);
    _mav_put_float_array(buf, 4, gyro_body_rad_s, 3);
    _mav_put_float_array(buf, 16, specific_force_body_m_s2, 3);
    _mav_put_float_array(buf, 28, joint_angle_rad, 2);
    _mav_put_uint16_t_array(buf, 36, rotor_speed_decirad_s, 4);
        memcpy(_MAV_PAYLOAD_NON_CONST(msg), buf, MAVLINK_MSG_ID_DSAM_SENSOR_LEN);
#else
    mavlink_dsam_sensor_t packet;
    packet.sample_time_us = sample_time_us;
    packet.status_flags = status_flags;
    mav_array_memcpy(packet.gyro_body_rad_s, gyro_body_rad_s, sizeof(float)*3);
    mav_array_memcpy(packet.specific_force_body_m_s2, specific_force_body_m_s2, sizeof(float)*3);
    mav_array_memcpy(packet.joint_angle_rad, joint_angle_rad, sizeof(float)*2);
    mav_array_memcpy(packet.rotor_speed_decirad_s, rotor_speed_decirad_s, sizeof(uint16_t)*4);
        memcpy(_MAV_PAYLOAD_NON_CONST(msg), &packet, MAVLINK_MSG_ID_DSAM_SENSOR_LEN);
#endif

    msg->msgid = MAVLINK_MSG_ID_DSAM_SENSOR;
    return mavlink_finalize_message(msg, system_id, component_id, MAVLINK_MSG_ID_DSAM_SENSOR_MIN_LEN, MAVLINK_MSG_ID_DSAM_SENSOR_LEN, MAVLINK_MSG_ID_DSAM_SENSOR_CRC);
}

/**
 * @brief Pack a dsam_sensor message
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param status MAVLink status structure
 * @param msg The MAVLink message to compress the data into
 *
 * @param sample_time_us [us] Sample time of the IMU measurement, flight controller clock, microseconds since its boot; wraps at 2^32 (71.6 min) and is unwrapped by the receiver.
 * @param gyro_body_rad_s [rad/s] Angular rate of the base in body frame B (FLU), rad/s.
 * @param specific_force_body_m_s2 [m/s/s] Accelerometer specific force (acceleration minus gravity) in body frame B (FLU), m/s^2; about +9.81 on z at rest.
 * @param rotor_speed_decirad_s [drad/s] Measured rotor speeds, rotors 1..4, in units of 0.1 rad/s (omega_rad_s = value / 10). The unit "drad/s" (0.1 rad/s) is not in MAVLink's strict unit list, which has no 0.1 rad/s unit; see the note at the top of dsam.xml.
 * @param joint_angle_rad [rad] Measured joint angles [eta1, eta2] in rad.
 * @param status_flags  Status bits (DSAM_SENSOR_FLAGS).
 * @return length of the message in bytes (excluding serial stream start sign)
 */
static inline uint16_t mavlink_msg_dsam_sensor_pack_status(uint8_t system_id, uint8_t component_id, mavlink_status_t *_status, mavlink_message_t* msg,
                               uint32_t sample_time_us, const float *gyro_body_rad_s, const float *specific_force_body_m_s2, const uint16_t *rotor_speed_decirad_s, const float *joint_angle_rad, uint8_t status_flags)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char buf[MAVLINK_MSG_ID_DSAM_SENSOR_LEN];
    _mav_put_uint32_t(buf, 0, sample_time_us);
    _mav_put_uint8_t(buf, 44, status_flags);
    _mav_put_float_array(buf, 4, gyro_body_rad_s, 3);
    _mav_put_float_array(buf, 16, specific_force_body_m_s2, 3);
    _mav_put_float_array(buf, 28, joint_angle_rad, 2);
    _mav_put_uint16_t_array(buf, 36, rotor_speed_decirad_s, 4);
        memcpy(_MAV_PAYLOAD_NON_CONST(msg), buf, MAVLINK_MSG_ID_DSAM_SENSOR_LEN);
#else
    mavlink_dsam_sensor_t packet;
    packet.sample_time_us = sample_time_us;
    packet.status_flags = status_flags;
    mav_array_memcpy(packet.gyro_body_rad_s, gyro_body_rad_s, sizeof(float)*3);
    mav_array_memcpy(packet.specific_force_body_m_s2, specific_force_body_m_s2, sizeof(float)*3);
    mav_array_memcpy(packet.joint_angle_rad, joint_angle_rad, sizeof(float)*2);
    mav_array_memcpy(packet.rotor_speed_decirad_s, rotor_speed_decirad_s, sizeof(uint16_t)*4);
        memcpy(_MAV_PAYLOAD_NON_CONST(msg), &packet, MAVLINK_MSG_ID_DSAM_SENSOR_LEN);
#endif

    msg->msgid = MAVLINK_MSG_ID_DSAM_SENSOR;
#if MAVLINK_CRC_EXTRA
    return mavlink_finalize_message_buffer(msg, system_id, component_id, _status, MAVLINK_MSG_ID_DSAM_SENSOR_MIN_LEN, MAVLINK_MSG_ID_DSAM_SENSOR_LEN, MAVLINK_MSG_ID_DSAM_SENSOR_CRC);
#else
    return mavlink_finalize_message_buffer(msg, system_id, component_id, _status, MAVLINK_MSG_ID_DSAM_SENSOR_MIN_LEN, MAVLINK_MSG_ID_DSAM_SENSOR_LEN);
#endif
}

/**
 * @brief Pack a dsam_sensor message on a channel
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param chan The MAVLink channel this message will be sent over
 * @param msg The MAVLink message to compress the data into
 * @param sample_time_us [us] Sample time of the IMU measurement, flight controller clock, microseconds since its boot; wraps at 2^32 (71.6 min) and is unwrapped by the receiver.
 * @param gyro_body_rad_s [rad/s] Angular rate of the base in body frame B (FLU), rad/s.
 * @param specific_force_body_m_s2 [m/s/s] Accelerometer specific force (acceleration minus gravity) in body frame B (FLU), m/s^2; about +9.81 on z at rest.
 * @param rotor_speed_decirad_s [drad/s] Measured rotor speeds, rotors 1..4, in units of 0.1 rad/s (omega_rad_s = value / 10). The unit "drad/s" (0.1 rad/s) is not in MAVLink's strict unit list, which has no 0.1 rad/s unit; see the note at the top of dsam.xml.
 * @param joint_angle_rad [rad] Measured joint angles [eta1, eta2] in rad.
 * @param status_flags  Status bits (DSAM_SENSOR_FLAGS).
 * @return length of the message in bytes (excluding serial stream start sign)
 */
static inline uint16_t mavlink_msg_dsam_sensor_pack_chan(uint8_t system_id, uint8_t component_id, uint8_t chan,
                               mavlink_message_t* msg,
                                   uint32_t sample_time_us,const float *gyro_body_rad_s,const float *specific_force_body_m_s2,const uint16_t *rotor_speed_decirad_s,const float *joint_angle_rad,uint8_t status_flags)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char buf[MAVLINK_MSG_ID_DSAM_SENSOR_LEN];
    _mav_put_uint32_t(buf, 0, sample_time_us);
    _mav_put_uint8_t(buf, 44, status_flags);
    _mav_put_float_array(buf, 4, gyro_body_rad_s, 3);
    _mav_put_float_array(buf, 16, specific_force_body_m_s2, 3);
    _mav_put_float_array(buf, 28, joint_angle_rad, 2);
    _mav_put_uint16_t_array(buf, 36, rotor_speed_decirad_s, 4);
        memcpy(_MAV_PAYLOAD_NON_CONST(msg), buf, MAVLINK_MSG_ID_DSAM_SENSOR_LEN);
#else
    mavlink_dsam_sensor_t packet;
    packet.sample_time_us = sample_time_us;
    packet.status_flags = status_flags;
    mav_array_memcpy(packet.gyro_body_rad_s, gyro_body_rad_s, sizeof(float)*3);
    mav_array_memcpy(packet.specific_force_body_m_s2, specific_force_body_m_s2, sizeof(float)*3);
    mav_array_memcpy(packet.joint_angle_rad, joint_angle_rad, sizeof(float)*2);
    mav_array_memcpy(packet.rotor_speed_decirad_s, rotor_speed_decirad_s, sizeof(uint16_t)*4);
        memcpy(_MAV_PAYLOAD_NON_CONST(msg), &packet, MAVLINK_MSG_ID_DSAM_SENSOR_LEN);
#endif

    msg->msgid = MAVLINK_MSG_ID_DSAM_SENSOR;
    return mavlink_finalize_message_chan(msg, system_id, component_id, chan, MAVLINK_MSG_ID_DSAM_SENSOR_MIN_LEN, MAVLINK_MSG_ID_DSAM_SENSOR_LEN, MAVLINK_MSG_ID_DSAM_SENSOR_CRC);
}

/**
 * @brief Encode a dsam_sensor struct
 *
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param msg The MAVLink message to compress the data into
 * @param dsam_sensor C-struct to read the message contents from
 */
static inline uint16_t mavlink_msg_dsam_sensor_encode(uint8_t system_id, uint8_t component_id, mavlink_message_t* msg, const mavlink_dsam_sensor_t* dsam_sensor)
{
    return mavlink_msg_dsam_sensor_pack(system_id, component_id, msg, dsam_sensor->sample_time_us, dsam_sensor->gyro_body_rad_s, dsam_sensor->specific_force_body_m_s2, dsam_sensor->rotor_speed_decirad_s, dsam_sensor->joint_angle_rad, dsam_sensor->status_flags);
}

/**
 * @brief Encode a dsam_sensor struct on a channel
 *
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param chan The MAVLink channel this message will be sent over
 * @param msg The MAVLink message to compress the data into
 * @param dsam_sensor C-struct to read the message contents from
 */
static inline uint16_t mavlink_msg_dsam_sensor_encode_chan(uint8_t system_id, uint8_t component_id, uint8_t chan, mavlink_message_t* msg, const mavlink_dsam_sensor_t* dsam_sensor)
{
    return mavlink_msg_dsam_sensor_pack_chan(system_id, component_id, chan, msg, dsam_sensor->sample_time_us, dsam_sensor->gyro_body_rad_s, dsam_sensor->specific_force_body_m_s2, dsam_sensor->rotor_speed_decirad_s, dsam_sensor->joint_angle_rad, dsam_sensor->status_flags);
}

/**
 * @brief Encode a dsam_sensor struct with provided status structure
 *
 * @param system_id ID of this system
 * @param component_id ID of this component (e.g. 200 for IMU)
 * @param status MAVLink status structure
 * @param msg The MAVLink message to compress the data into
 * @param dsam_sensor C-struct to read the message contents from
 */
static inline uint16_t mavlink_msg_dsam_sensor_encode_status(uint8_t system_id, uint8_t component_id, mavlink_status_t* _status, mavlink_message_t* msg, const mavlink_dsam_sensor_t* dsam_sensor)
{
    return mavlink_msg_dsam_sensor_pack_status(system_id, component_id, _status, msg,  dsam_sensor->sample_time_us, dsam_sensor->gyro_body_rad_s, dsam_sensor->specific_force_body_m_s2, dsam_sensor->rotor_speed_decirad_s, dsam_sensor->joint_angle_rad, dsam_sensor->status_flags);
}

/**
 * @brief Send a dsam_sensor message
 * @param chan MAVLink channel to send the message
 *
 * @param sample_time_us [us] Sample time of the IMU measurement, flight controller clock, microseconds since its boot; wraps at 2^32 (71.6 min) and is unwrapped by the receiver.
 * @param gyro_body_rad_s [rad/s] Angular rate of the base in body frame B (FLU), rad/s.
 * @param specific_force_body_m_s2 [m/s/s] Accelerometer specific force (acceleration minus gravity) in body frame B (FLU), m/s^2; about +9.81 on z at rest.
 * @param rotor_speed_decirad_s [drad/s] Measured rotor speeds, rotors 1..4, in units of 0.1 rad/s (omega_rad_s = value / 10). The unit "drad/s" (0.1 rad/s) is not in MAVLink's strict unit list, which has no 0.1 rad/s unit; see the note at the top of dsam.xml.
 * @param joint_angle_rad [rad] Measured joint angles [eta1, eta2] in rad.
 * @param status_flags  Status bits (DSAM_SENSOR_FLAGS).
 */
#ifdef MAVLINK_USE_CONVENIENCE_FUNCTIONS

static inline void mavlink_msg_dsam_sensor_send(mavlink_channel_t chan, uint32_t sample_time_us, const float *gyro_body_rad_s, const float *specific_force_body_m_s2, const uint16_t *rotor_speed_decirad_s, const float *joint_angle_rad, uint8_t status_flags)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char buf[MAVLINK_MSG_ID_DSAM_SENSOR_LEN];
    _mav_put_uint32_t(buf, 0, sample_time_us);
    _mav_put_uint8_t(buf, 44, status_flags);
    _mav_put_float_array(buf, 4, gyro_body_rad_s, 3);
    _mav_put_float_array(buf, 16, specific_force_body_m_s2, 3);
    _mav_put_float_array(buf, 28, joint_angle_rad, 2);
    _mav_put_uint16_t_array(buf, 36, rotor_speed_decirad_s, 4);
    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_SENSOR, buf, MAVLINK_MSG_ID_DSAM_SENSOR_MIN_LEN, MAVLINK_MSG_ID_DSAM_SENSOR_LEN, MAVLINK_MSG_ID_DSAM_SENSOR_CRC);
#else
    mavlink_dsam_sensor_t packet;
    packet.sample_time_us = sample_time_us;
    packet.status_flags = status_flags;
    mav_array_memcpy(packet.gyro_body_rad_s, gyro_body_rad_s, sizeof(float)*3);
    mav_array_memcpy(packet.specific_force_body_m_s2, specific_force_body_m_s2, sizeof(float)*3);
    mav_array_memcpy(packet.joint_angle_rad, joint_angle_rad, sizeof(float)*2);
    mav_array_memcpy(packet.rotor_speed_decirad_s, rotor_speed_decirad_s, sizeof(uint16_t)*4);
    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_SENSOR, (const char *)&packet, MAVLINK_MSG_ID_DSAM_SENSOR_MIN_LEN, MAVLINK_MSG_ID_DSAM_SENSOR_LEN, MAVLINK_MSG_ID_DSAM_SENSOR_CRC);
#endif
}

/**
 * @brief Send a dsam_sensor message
 * @param chan MAVLink channel to send the message
 * @param struct The MAVLink struct to serialize
 */
static inline void mavlink_msg_dsam_sensor_send_struct(mavlink_channel_t chan, const mavlink_dsam_sensor_t* dsam_sensor)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    mavlink_msg_dsam_sensor_send(chan, dsam_sensor->sample_time_us, dsam_sensor->gyro_body_rad_s, dsam_sensor->specific_force_body_m_s2, dsam_sensor->rotor_speed_decirad_s, dsam_sensor->joint_angle_rad, dsam_sensor->status_flags);
#else
    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_SENSOR, (const char *)dsam_sensor, MAVLINK_MSG_ID_DSAM_SENSOR_MIN_LEN, MAVLINK_MSG_ID_DSAM_SENSOR_LEN, MAVLINK_MSG_ID_DSAM_SENSOR_CRC);
#endif
}

#if MAVLINK_MSG_ID_DSAM_SENSOR_LEN <= MAVLINK_MAX_PAYLOAD_LEN
/*
  This variant of _send() can be used to save stack space by reusing
  memory from the receive buffer.  The caller provides a
  mavlink_message_t which is the size of a full mavlink message. This
  is usually the receive buffer for the channel, and allows a reply to an
  incoming message with minimum stack space usage.
 */
static inline void mavlink_msg_dsam_sensor_send_buf(mavlink_message_t *msgbuf, mavlink_channel_t chan,  uint32_t sample_time_us, const float *gyro_body_rad_s, const float *specific_force_body_m_s2, const uint16_t *rotor_speed_decirad_s, const float *joint_angle_rad, uint8_t status_flags)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    char *buf = (char *)msgbuf;
    _mav_put_uint32_t(buf, 0, sample_time_us);
    _mav_put_uint8_t(buf, 44, status_flags);
    _mav_put_float_array(buf, 4, gyro_body_rad_s, 3);
    _mav_put_float_array(buf, 16, specific_force_body_m_s2, 3);
    _mav_put_float_array(buf, 28, joint_angle_rad, 2);
    _mav_put_uint16_t_array(buf, 36, rotor_speed_decirad_s, 4);
    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_SENSOR, buf, MAVLINK_MSG_ID_DSAM_SENSOR_MIN_LEN, MAVLINK_MSG_ID_DSAM_SENSOR_LEN, MAVLINK_MSG_ID_DSAM_SENSOR_CRC);
#else
    mavlink_dsam_sensor_t *packet = (mavlink_dsam_sensor_t *)msgbuf;
    packet->sample_time_us = sample_time_us;
    packet->status_flags = status_flags;
    mav_array_memcpy(packet->gyro_body_rad_s, gyro_body_rad_s, sizeof(float)*3);
    mav_array_memcpy(packet->specific_force_body_m_s2, specific_force_body_m_s2, sizeof(float)*3);
    mav_array_memcpy(packet->joint_angle_rad, joint_angle_rad, sizeof(float)*2);
    mav_array_memcpy(packet->rotor_speed_decirad_s, rotor_speed_decirad_s, sizeof(uint16_t)*4);
    _mav_finalize_message_chan_send(chan, MAVLINK_MSG_ID_DSAM_SENSOR, (const char *)packet, MAVLINK_MSG_ID_DSAM_SENSOR_MIN_LEN, MAVLINK_MSG_ID_DSAM_SENSOR_LEN, MAVLINK_MSG_ID_DSAM_SENSOR_CRC);
#endif
}
#endif

#endif

// MESSAGE DSAM_SENSOR UNPACKING


/**
 * @brief Get field sample_time_us from dsam_sensor message
 *
 * @return [us] Sample time of the IMU measurement, flight controller clock, microseconds since its boot; wraps at 2^32 (71.6 min) and is unwrapped by the receiver.
 */
static inline uint32_t mavlink_msg_dsam_sensor_get_sample_time_us(const mavlink_message_t* msg)
{
    return _MAV_RETURN_uint32_t(msg,  0);
}

/**
 * @brief Get field gyro_body_rad_s from dsam_sensor message
 *
 * @return [rad/s] Angular rate of the base in body frame B (FLU), rad/s.
 */
static inline uint16_t mavlink_msg_dsam_sensor_get_gyro_body_rad_s(const mavlink_message_t* msg, float *gyro_body_rad_s)
{
    return _MAV_RETURN_float_array(msg, gyro_body_rad_s, 3,  4);
}

/**
 * @brief Get field specific_force_body_m_s2 from dsam_sensor message
 *
 * @return [m/s/s] Accelerometer specific force (acceleration minus gravity) in body frame B (FLU), m/s^2; about +9.81 on z at rest.
 */
static inline uint16_t mavlink_msg_dsam_sensor_get_specific_force_body_m_s2(const mavlink_message_t* msg, float *specific_force_body_m_s2)
{
    return _MAV_RETURN_float_array(msg, specific_force_body_m_s2, 3,  16);
}

/**
 * @brief Get field rotor_speed_decirad_s from dsam_sensor message
 *
 * @return [drad/s] Measured rotor speeds, rotors 1..4, in units of 0.1 rad/s (omega_rad_s = value / 10). The unit "drad/s" (0.1 rad/s) is not in MAVLink's strict unit list, which has no 0.1 rad/s unit; see the note at the top of dsam.xml.
 */
static inline uint16_t mavlink_msg_dsam_sensor_get_rotor_speed_decirad_s(const mavlink_message_t* msg, uint16_t *rotor_speed_decirad_s)
{
    return _MAV_RETURN_uint16_t_array(msg, rotor_speed_decirad_s, 4,  36);
}

/**
 * @brief Get field joint_angle_rad from dsam_sensor message
 *
 * @return [rad] Measured joint angles [eta1, eta2] in rad.
 */
static inline uint16_t mavlink_msg_dsam_sensor_get_joint_angle_rad(const mavlink_message_t* msg, float *joint_angle_rad)
{
    return _MAV_RETURN_float_array(msg, joint_angle_rad, 2,  28);
}

/**
 * @brief Get field status_flags from dsam_sensor message
 *
 * @return  Status bits (DSAM_SENSOR_FLAGS).
 */
static inline uint8_t mavlink_msg_dsam_sensor_get_status_flags(const mavlink_message_t* msg)
{
    return _MAV_RETURN_uint8_t(msg,  44);
}

/**
 * @brief Decode a dsam_sensor message into a struct
 *
 * @param msg The message to decode
 * @param dsam_sensor C-struct to decode the message contents into
 */
static inline void mavlink_msg_dsam_sensor_decode(const mavlink_message_t* msg, mavlink_dsam_sensor_t* dsam_sensor)
{
#if MAVLINK_NEED_BYTE_SWAP || !MAVLINK_ALIGNED_FIELDS
    dsam_sensor->sample_time_us = mavlink_msg_dsam_sensor_get_sample_time_us(msg);
    mavlink_msg_dsam_sensor_get_gyro_body_rad_s(msg, dsam_sensor->gyro_body_rad_s);
    mavlink_msg_dsam_sensor_get_specific_force_body_m_s2(msg, dsam_sensor->specific_force_body_m_s2);
    mavlink_msg_dsam_sensor_get_joint_angle_rad(msg, dsam_sensor->joint_angle_rad);
    mavlink_msg_dsam_sensor_get_rotor_speed_decirad_s(msg, dsam_sensor->rotor_speed_decirad_s);
    dsam_sensor->status_flags = mavlink_msg_dsam_sensor_get_status_flags(msg);
#else
        uint8_t len = msg->len < MAVLINK_MSG_ID_DSAM_SENSOR_LEN? msg->len : MAVLINK_MSG_ID_DSAM_SENSOR_LEN;
        memset(dsam_sensor, 0, MAVLINK_MSG_ID_DSAM_SENSOR_LEN);
    memcpy(dsam_sensor, _MAV_PAYLOAD(msg), len);
#endif
}
