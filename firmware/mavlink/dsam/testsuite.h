/** @file
 *    @brief MAVLink comm protocol testsuite generated from dsam.xml
 *    @see https://mavlink.io/en/
 */
#pragma once
#ifndef DSAM_TESTSUITE_H
#define DSAM_TESTSUITE_H

#ifdef __cplusplus
extern "C" {
#endif

#ifndef MAVLINK_TEST_ALL
#define MAVLINK_TEST_ALL
static void mavlink_test_common(uint8_t, uint8_t, mavlink_message_t *last_msg);
static void mavlink_test_dsam(uint8_t, uint8_t, mavlink_message_t *last_msg);

static void mavlink_test_all(uint8_t system_id, uint8_t component_id, mavlink_message_t *last_msg)
{
    mavlink_test_common(system_id, component_id, last_msg);
    mavlink_test_dsam(system_id, component_id, last_msg);
}
#endif

#include "../common/testsuite.h"


static void mavlink_test_dsam_rotor_speed_cmd(uint8_t system_id, uint8_t component_id, mavlink_message_t *last_msg)
{
#ifdef MAVLINK_STATUS_FLAG_OUT_MAVLINK1
    mavlink_status_t *status = mavlink_get_channel_status(MAVLINK_COMM_0);
        if ((status->flags & MAVLINK_STATUS_FLAG_OUT_MAVLINK1) && MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD >= 256) {
            return;
        }
#endif
    mavlink_message_t msg;
        uint8_t buffer[MAVLINK_MAX_PACKET_LEN];
        uint16_t i;
    mavlink_dsam_rotor_speed_cmd_t packet_in = {
        963497464,{ 17443, 17444, 17445, 17446 },41,108
    };
    mavlink_dsam_rotor_speed_cmd_t packet1, packet2;
        memset(&packet1, 0, sizeof(packet1));
        packet1.sample_time_us = packet_in.sample_time_us;
        packet1.target_system = packet_in.target_system;
        packet1.target_component = packet_in.target_component;
        
        mav_array_memcpy(packet1.rotor_speed_cmd_decirad_s, packet_in.rotor_speed_cmd_decirad_s, sizeof(uint16_t)*4);
        
#ifdef MAVLINK_STATUS_FLAG_OUT_MAVLINK1
        if (status->flags & MAVLINK_STATUS_FLAG_OUT_MAVLINK1) {
           // cope with extensions
           memset(MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_MIN_LEN + (char *)&packet1, 0, sizeof(packet1)-MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD_MIN_LEN);
        }
#endif
        memset(&packet2, 0, sizeof(packet2));
    mavlink_msg_dsam_rotor_speed_cmd_encode(system_id, component_id, &msg, &packet1);
    mavlink_msg_dsam_rotor_speed_cmd_decode(&msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);

        memset(&packet2, 0, sizeof(packet2));
    mavlink_msg_dsam_rotor_speed_cmd_pack(system_id, component_id, &msg , packet1.target_system , packet1.target_component , packet1.sample_time_us , packet1.rotor_speed_cmd_decirad_s );
    mavlink_msg_dsam_rotor_speed_cmd_decode(&msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);

        memset(&packet2, 0, sizeof(packet2));
    mavlink_msg_dsam_rotor_speed_cmd_pack_chan(system_id, component_id, MAVLINK_COMM_0, &msg , packet1.target_system , packet1.target_component , packet1.sample_time_us , packet1.rotor_speed_cmd_decirad_s );
    mavlink_msg_dsam_rotor_speed_cmd_decode(&msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);

        memset(&packet2, 0, sizeof(packet2));
        mavlink_msg_to_send_buffer(buffer, &msg);
        for (i=0; i<mavlink_msg_get_send_buffer_length(&msg); i++) {
            comm_send_ch(MAVLINK_COMM_0, buffer[i]);
        }
    mavlink_msg_dsam_rotor_speed_cmd_decode(last_msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);
        
        memset(&packet2, 0, sizeof(packet2));
    mavlink_msg_dsam_rotor_speed_cmd_send(MAVLINK_COMM_1 , packet1.target_system , packet1.target_component , packet1.sample_time_us , packet1.rotor_speed_cmd_decirad_s );
    mavlink_msg_dsam_rotor_speed_cmd_decode(last_msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);

#ifdef MAVLINK_HAVE_GET_MESSAGE_INFO
    MAVLINK_ASSERT(mavlink_get_message_info_by_name("DSAM_ROTOR_SPEED_CMD") != NULL);
    MAVLINK_ASSERT(mavlink_get_message_info_by_id(MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD) != NULL);
#endif
}

static void mavlink_test_dsam_joint_position_cmd(uint8_t system_id, uint8_t component_id, mavlink_message_t *last_msg)
{
#ifdef MAVLINK_STATUS_FLAG_OUT_MAVLINK1
    mavlink_status_t *status = mavlink_get_channel_status(MAVLINK_COMM_0);
        if ((status->flags & MAVLINK_STATUS_FLAG_OUT_MAVLINK1) && MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD >= 256) {
            return;
        }
#endif
    mavlink_message_t msg;
        uint8_t buffer[MAVLINK_MAX_PACKET_LEN];
        uint16_t i;
    mavlink_dsam_joint_position_cmd_t packet_in = {
        963497464,{ 45.0, 46.0 },41,108
    };
    mavlink_dsam_joint_position_cmd_t packet1, packet2;
        memset(&packet1, 0, sizeof(packet1));
        packet1.sample_time_us = packet_in.sample_time_us;
        packet1.target_system = packet_in.target_system;
        packet1.target_component = packet_in.target_component;
        
        mav_array_memcpy(packet1.joint_pos_cmd_rad, packet_in.joint_pos_cmd_rad, sizeof(float)*2);
        
#ifdef MAVLINK_STATUS_FLAG_OUT_MAVLINK1
        if (status->flags & MAVLINK_STATUS_FLAG_OUT_MAVLINK1) {
           // cope with extensions
           memset(MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_MIN_LEN + (char *)&packet1, 0, sizeof(packet1)-MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD_MIN_LEN);
        }
#endif
        memset(&packet2, 0, sizeof(packet2));
    mavlink_msg_dsam_joint_position_cmd_encode(system_id, component_id, &msg, &packet1);
    mavlink_msg_dsam_joint_position_cmd_decode(&msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);

        memset(&packet2, 0, sizeof(packet2));
    mavlink_msg_dsam_joint_position_cmd_pack(system_id, component_id, &msg , packet1.target_system , packet1.target_component , packet1.sample_time_us , packet1.joint_pos_cmd_rad );
    mavlink_msg_dsam_joint_position_cmd_decode(&msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);

        memset(&packet2, 0, sizeof(packet2));
    mavlink_msg_dsam_joint_position_cmd_pack_chan(system_id, component_id, MAVLINK_COMM_0, &msg , packet1.target_system , packet1.target_component , packet1.sample_time_us , packet1.joint_pos_cmd_rad );
    mavlink_msg_dsam_joint_position_cmd_decode(&msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);

        memset(&packet2, 0, sizeof(packet2));
        mavlink_msg_to_send_buffer(buffer, &msg);
        for (i=0; i<mavlink_msg_get_send_buffer_length(&msg); i++) {
            comm_send_ch(MAVLINK_COMM_0, buffer[i]);
        }
    mavlink_msg_dsam_joint_position_cmd_decode(last_msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);
        
        memset(&packet2, 0, sizeof(packet2));
    mavlink_msg_dsam_joint_position_cmd_send(MAVLINK_COMM_1 , packet1.target_system , packet1.target_component , packet1.sample_time_us , packet1.joint_pos_cmd_rad );
    mavlink_msg_dsam_joint_position_cmd_decode(last_msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);

#ifdef MAVLINK_HAVE_GET_MESSAGE_INFO
    MAVLINK_ASSERT(mavlink_get_message_info_by_name("DSAM_JOINT_POSITION_CMD") != NULL);
    MAVLINK_ASSERT(mavlink_get_message_info_by_id(MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD) != NULL);
#endif
}

static void mavlink_test_dsam_sensor(uint8_t system_id, uint8_t component_id, mavlink_message_t *last_msg)
{
#ifdef MAVLINK_STATUS_FLAG_OUT_MAVLINK1
    mavlink_status_t *status = mavlink_get_channel_status(MAVLINK_COMM_0);
        if ((status->flags & MAVLINK_STATUS_FLAG_OUT_MAVLINK1) && MAVLINK_MSG_ID_DSAM_SENSOR >= 256) {
            return;
        }
#endif
    mavlink_message_t msg;
        uint8_t buffer[MAVLINK_MAX_PACKET_LEN];
        uint16_t i;
    mavlink_dsam_sensor_t packet_in = {
        963497464,{ 45.0, 46.0, 47.0 },{ 129.0, 130.0, 131.0 },{ 213.0, 214.0 },{ 19107, 19108, 19109, 19110 },137
    };
    mavlink_dsam_sensor_t packet1, packet2;
        memset(&packet1, 0, sizeof(packet1));
        packet1.sample_time_us = packet_in.sample_time_us;
        packet1.status_flags = packet_in.status_flags;
        
        mav_array_memcpy(packet1.gyro_body_rad_s, packet_in.gyro_body_rad_s, sizeof(float)*3);
        mav_array_memcpy(packet1.specific_force_body_m_s2, packet_in.specific_force_body_m_s2, sizeof(float)*3);
        mav_array_memcpy(packet1.joint_angle_rad, packet_in.joint_angle_rad, sizeof(float)*2);
        mav_array_memcpy(packet1.rotor_speed_decirad_s, packet_in.rotor_speed_decirad_s, sizeof(uint16_t)*4);
        
#ifdef MAVLINK_STATUS_FLAG_OUT_MAVLINK1
        if (status->flags & MAVLINK_STATUS_FLAG_OUT_MAVLINK1) {
           // cope with extensions
           memset(MAVLINK_MSG_ID_DSAM_SENSOR_MIN_LEN + (char *)&packet1, 0, sizeof(packet1)-MAVLINK_MSG_ID_DSAM_SENSOR_MIN_LEN);
        }
#endif
        memset(&packet2, 0, sizeof(packet2));
    mavlink_msg_dsam_sensor_encode(system_id, component_id, &msg, &packet1);
    mavlink_msg_dsam_sensor_decode(&msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);

        memset(&packet2, 0, sizeof(packet2));
    mavlink_msg_dsam_sensor_pack(system_id, component_id, &msg , packet1.sample_time_us , packet1.gyro_body_rad_s , packet1.specific_force_body_m_s2 , packet1.rotor_speed_decirad_s , packet1.joint_angle_rad , packet1.status_flags );
    mavlink_msg_dsam_sensor_decode(&msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);

        memset(&packet2, 0, sizeof(packet2));
    mavlink_msg_dsam_sensor_pack_chan(system_id, component_id, MAVLINK_COMM_0, &msg , packet1.sample_time_us , packet1.gyro_body_rad_s , packet1.specific_force_body_m_s2 , packet1.rotor_speed_decirad_s , packet1.joint_angle_rad , packet1.status_flags );
    mavlink_msg_dsam_sensor_decode(&msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);

        memset(&packet2, 0, sizeof(packet2));
        mavlink_msg_to_send_buffer(buffer, &msg);
        for (i=0; i<mavlink_msg_get_send_buffer_length(&msg); i++) {
            comm_send_ch(MAVLINK_COMM_0, buffer[i]);
        }
    mavlink_msg_dsam_sensor_decode(last_msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);
        
        memset(&packet2, 0, sizeof(packet2));
    mavlink_msg_dsam_sensor_send(MAVLINK_COMM_1 , packet1.sample_time_us , packet1.gyro_body_rad_s , packet1.specific_force_body_m_s2 , packet1.rotor_speed_decirad_s , packet1.joint_angle_rad , packet1.status_flags );
    mavlink_msg_dsam_sensor_decode(last_msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);

#ifdef MAVLINK_HAVE_GET_MESSAGE_INFO
    MAVLINK_ASSERT(mavlink_get_message_info_by_name("DSAM_SENSOR") != NULL);
    MAVLINK_ASSERT(mavlink_get_message_info_by_id(MAVLINK_MSG_ID_DSAM_SENSOR) != NULL);
#endif
}

static void mavlink_test_dsam_controller_status(uint8_t system_id, uint8_t component_id, mavlink_message_t *last_msg)
{
#ifdef MAVLINK_STATUS_FLAG_OUT_MAVLINK1
    mavlink_status_t *status = mavlink_get_channel_status(MAVLINK_COMM_0);
        if ((status->flags & MAVLINK_STATUS_FLAG_OUT_MAVLINK1) && MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS >= 256) {
            return;
        }
#endif
    mavlink_message_t msg;
        uint8_t buffer[MAVLINK_MAX_PACKET_LEN];
        uint16_t i;
    mavlink_dsam_controller_status_t packet_in = {
        963497464,45.0,73.0,101.0,18067,18171,65,18327,18431,192.0
    };
    mavlink_dsam_controller_status_t packet1, packet2;
        memset(&packet1, 0, sizeof(packet1));
        packet1.time_boot_ms = packet_in.time_boot_ms;
        packet1.ee_pos_err_m = packet_in.ee_pos_err_m;
        packet1.tick_latency_ms = packet_in.tick_latency_ms;
        packet1.nmpc_solve_ms = packet_in.nmpc_solve_ms;
        packet1.failsafe_flags = packet_in.failsafe_flags;
        packet1.deadline_misses = packet_in.deadline_misses;
        packet1.state = packet_in.state;
        packet1.ekf_rejected_poses = packet_in.ekf_rejected_poses;
        packet1.ekf_reanchors = packet_in.ekf_reanchors;
        packet1.ekf_nis_mean = packet_in.ekf_nis_mean;
        
        
#ifdef MAVLINK_STATUS_FLAG_OUT_MAVLINK1
        if (status->flags & MAVLINK_STATUS_FLAG_OUT_MAVLINK1) {
           // cope with extensions
           memset(MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_MIN_LEN + (char *)&packet1, 0, sizeof(packet1)-MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS_MIN_LEN);
        }
#endif
        memset(&packet2, 0, sizeof(packet2));
    mavlink_msg_dsam_controller_status_encode(system_id, component_id, &msg, &packet1);
    mavlink_msg_dsam_controller_status_decode(&msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);

        memset(&packet2, 0, sizeof(packet2));
    mavlink_msg_dsam_controller_status_pack(system_id, component_id, &msg , packet1.time_boot_ms , packet1.state , packet1.failsafe_flags , packet1.ee_pos_err_m , packet1.tick_latency_ms , packet1.nmpc_solve_ms , packet1.deadline_misses , packet1.ekf_rejected_poses , packet1.ekf_reanchors , packet1.ekf_nis_mean );
    mavlink_msg_dsam_controller_status_decode(&msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);

        memset(&packet2, 0, sizeof(packet2));
    mavlink_msg_dsam_controller_status_pack_chan(system_id, component_id, MAVLINK_COMM_0, &msg , packet1.time_boot_ms , packet1.state , packet1.failsafe_flags , packet1.ee_pos_err_m , packet1.tick_latency_ms , packet1.nmpc_solve_ms , packet1.deadline_misses , packet1.ekf_rejected_poses , packet1.ekf_reanchors , packet1.ekf_nis_mean );
    mavlink_msg_dsam_controller_status_decode(&msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);

        memset(&packet2, 0, sizeof(packet2));
        mavlink_msg_to_send_buffer(buffer, &msg);
        for (i=0; i<mavlink_msg_get_send_buffer_length(&msg); i++) {
            comm_send_ch(MAVLINK_COMM_0, buffer[i]);
        }
    mavlink_msg_dsam_controller_status_decode(last_msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);
        
        memset(&packet2, 0, sizeof(packet2));
    mavlink_msg_dsam_controller_status_send(MAVLINK_COMM_1 , packet1.time_boot_ms , packet1.state , packet1.failsafe_flags , packet1.ee_pos_err_m , packet1.tick_latency_ms , packet1.nmpc_solve_ms , packet1.deadline_misses , packet1.ekf_rejected_poses , packet1.ekf_reanchors , packet1.ekf_nis_mean );
    mavlink_msg_dsam_controller_status_decode(last_msg, &packet2);
        MAVLINK_ASSERT(memcmp(&packet1, &packet2, sizeof(packet1)) == 0);

#ifdef MAVLINK_HAVE_GET_MESSAGE_INFO
    MAVLINK_ASSERT(mavlink_get_message_info_by_name("DSAM_CONTROLLER_STATUS") != NULL);
    MAVLINK_ASSERT(mavlink_get_message_info_by_id(MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS) != NULL);
#endif
}

static void mavlink_test_dsam(uint8_t system_id, uint8_t component_id, mavlink_message_t *last_msg)
{
    mavlink_test_dsam_rotor_speed_cmd(system_id, component_id, last_msg);
    mavlink_test_dsam_joint_position_cmd(system_id, component_id, last_msg);
    mavlink_test_dsam_sensor(system_id, component_id, last_msg);
    mavlink_test_dsam_controller_status(system_id, component_id, last_msg);
}

#ifdef __cplusplus
}
#endif // __cplusplus
#endif // DSAM_TESTSUITE_H
