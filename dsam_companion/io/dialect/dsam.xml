<?xml version="1.0"?>
<!--
  DSAM companion dialect: the wire between the companion computer and the flight controller of
  the dual-joint aerial manipulator (DSAM). MAVLink 2 only (3-byte message ids).

  Message id block 28400 - 28409 (reserved here for this dialect; 28400 - 28403 used).
  Checked free against the public dialects that allocate ids (common 300-10000 and 12900-12999,
  ASLUAV 8000-8999, uAvionix 10001-10999, loweheiser 10151, ardupilotmega 11000-11999,
  test/python_array_test 17000-17999, marsh 24400-24499, icarous 42000-42999, cubepilot
  50000-50099, ras_a 51000-51999, csAirLink 52000-52099, stemstudios 52600-52609, LISUM
  58880-59519, storm32/AVSSUAS 60000-60099).

  Frames and conventions (dsam_companion/config/vehicle.py): body frame B is x forward,
  y left, z up (FLU; NOT the FRD of PX4/ArduPilot). Rotor order 1..4 and joint order
  [eta1, eta2] are those of the vehicle parameter set.

  Rotor speeds are unsigned 16-bit integers in units of 0.1 rad/s ("decirad/s"): a rotor
  cannot spin backwards, NaN cannot be encoded, and the frames stay small enough for
  500 Hz in both directions over a 921600 baud UART (tools/link_budget.py).
  Their units attribute "drad/s" is not in mavschema.xsd's SI_Unit list, so
  mavgen with its strict-units option rejects exactly these two fields: no listed unit is 0.1 rad/s
  (the list has rad/s, mrad/s, deg/s, ddeg/s, cdeg/s, rpm; the multiplier attribute offers
  only 1E-2, 2E-3 and 360/255), and re-scaling the wire to a listed unit would either cut
  the range below the rotors' speeds (uint16 ddeg/s ends at 114 rad/s) or change every
  value peers send (rpm). The wire stays; mavgen without strict units accepts it.
  Enums may be extended without breaking the wire; any change of a message's name, fields,
  types or order changes its CRC_EXTRA (pinned in tests/io/test_dialect.py).
-->
<mavlink>
  <include>common.xml</include>
  <enums>
    <enum name="DSAM_SENSOR_FLAGS" bitmask="true">
      <description>Status bits of DSAM_SENSOR, set by the flight controller.</description>
      <entry value="1" name="DSAM_SENSOR_FLAGS_ARMED">
        <description>Motors armed.</description>
      </entry>
      <entry value="2" name="DSAM_SENSOR_FLAGS_CMD_TIMEOUT">
        <description>The flight controller's command-timeout failsafe is active (no fresh rotor command); motors are in their safe state.</description>
      </entry>
      <entry value="4" name="DSAM_SENSOR_FLAGS_GYRO_SATURATED">
        <description>At least one gyro axis is at its measurement limit.</description>
      </entry>
      <entry value="8" name="DSAM_SENSOR_FLAGS_ACCEL_SATURATED">
        <description>At least one accelerometer axis is at its measurement limit.</description>
      </entry>
      <entry value="16" name="DSAM_SENSOR_FLAGS_ROTOR_STALE">
        <description>Rotor speed telemetry is stale (values repeat the last good ones).</description>
      </entry>
      <entry value="32" name="DSAM_SENSOR_FLAGS_JOINT_STALE">
        <description>Joint angle telemetry is stale (values repeat the last good ones).</description>
      </entry>
    </enum>
    <enum name="DSAM_COMPANION_STATE">
      <description>State of the companion's flight state machine (DSAM_CONTROLLER_STATUS.state, and the custom_mode of the companion's HEARTBEAT).</description>
      <entry value="0" name="DSAM_COMPANION_STATE_BOOT">
        <description>Starting; no sensor data yet.</description>
      </entry>
      <entry value="1" name="DSAM_COMPANION_STATE_SENSORS_ALIVE">
        <description>Sensor stream and mocap are alive.</description>
      </entry>
      <entry value="2" name="DSAM_COMPANION_STATE_ESTIMATOR_CONVERGED">
        <description>State estimate converged; ready to arm.</description>
      </entry>
      <entry value="3" name="DSAM_COMPANION_STATE_ARMED">
        <description>Armed on the ground.</description>
      </entry>
      <entry value="4" name="DSAM_COMPANION_STATE_TAKEOFF">
        <description>Taking off.</description>
      </entry>
      <entry value="5" name="DSAM_COMPANION_STATE_HOVER">
        <description>Holding position.</description>
      </entry>
      <entry value="6" name="DSAM_COMPANION_STATE_TRAJECTORY">
        <description>Flying a reference trajectory.</description>
      </entry>
      <entry value="7" name="DSAM_COMPANION_STATE_LAND">
        <description>Landing.</description>
      </entry>
      <entry value="8" name="DSAM_COMPANION_STATE_DISARMED">
        <description>Landed and disarmed.</description>
      </entry>
      <entry value="9" name="DSAM_COMPANION_STATE_FAILSAFE">
        <description>A failsafe is in control (see failsafe_flags).</description>
      </entry>
      <entry value="10" name="DSAM_COMPANION_STATE_CRASHED">
        <description>Attitude beyond the crash limit in flight: motors stopped, disarmed; never reported as landed.</description>
      </entry>
      <entry value="11" name="DSAM_COMPANION_STATE_TOUCHDOWN">
        <description>On the ground after a landing, rotors ramping down before the disarm.</description>
      </entry>
    </enum>
    <enum name="DSAM_FAILSAFE_FLAGS" bitmask="true">
      <description>Active failsafe causes (DSAM_CONTROLLER_STATUS.failsafe_flags).</description>
      <entry value="1" name="DSAM_FAILSAFE_FLAGS_MOCAP_LOST">
        <description>Motion capture lost.</description>
      </entry>
      <entry value="2" name="DSAM_FAILSAFE_FLAGS_LINK_LOST">
        <description>MAVLink link to the flight controller lost.</description>
      </entry>
      <entry value="4" name="DSAM_FAILSAFE_FLAGS_NMPC_FAILURE">
        <description>NMPC solve failed; fallback command in use.</description>
      </entry>
      <entry value="8" name="DSAM_FAILSAFE_FLAGS_DEADLINE_OVERRUN">
        <description>Control tick missed its deadline.</description>
      </entry>
      <entry value="16" name="DSAM_FAILSAFE_FLAGS_NONFINITE_COMMAND">
        <description>A non-finite command was computed and withheld.</description>
      </entry>
      <entry value="32" name="DSAM_FAILSAFE_FLAGS_ESTIMATOR_DIVERGED">
        <description>State estimator diverged.</description>
      </entry>
      <entry value="64" name="DSAM_FAILSAFE_FLAGS_OPERATOR_ABORT">
        <description>Operator abort.</description>
      </entry>
      <entry value="128" name="DSAM_FAILSAFE_FLAGS_CRASH">
        <description>Attitude beyond the crash limit in flight: motors stopped.</description>
      </entry>
      <entry value="256" name="DSAM_FAILSAFE_FLAGS_FC_CLOCK_RESET">
        <description>The flight controller's sample clock went backwards or jumped: handled as a link fault.</description>
      </entry>
      <entry value="512" name="DSAM_FAILSAFE_FLAGS_TRACKING_ERROR">
        <description>Base too far from its reference: landing.</description>
      </entry>
      <entry value="1024" name="DSAM_FAILSAFE_FLAGS_DEADLINE_SUSTAINED">
        <description>Control ticks missed their deadline persistently: landing before control is lost.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="28400" name="DSAM_ROTOR_SPEED_CMD">
      <description>Rotor speed command, companion to flight controller, sent every control tick (500 Hz). The flight controller applies it until a newer one arrives or its command timeout expires.</description>
      <field type="uint8_t" name="target_system">System ID of the flight controller.</field>
      <field type="uint8_t" name="target_component">Component ID of the flight controller.</field>
      <field type="uint32_t" name="sample_time_us" units="us">sample_time_us of the DSAM_SENSOR frame this command was computed from (flight controller clock, microseconds since its boot, wraps at 2^32). Identifies the command's control tick; the flight controller uses it to measure latency and the lockstep SITL to match command and step.</field>
      <field type="uint16_t[4]" name="rotor_speed_cmd_decirad_s" units="drad/s">Commanded rotor speeds, rotors 1..4, in units of 0.1 rad/s (value = round(10 * omega_rad_s)); 0 = stopped. The unit "drad/s" (0.1 rad/s) is not in MAVLink's strict unit list, which has no 0.1 rad/s unit; see the note at the top of dsam.xml.</field>
    </message>
    <message id="28401" name="DSAM_JOINT_POSITION_CMD">
      <description>Dynamixel joint position command, companion to flight controller (which forwards it to the servo bus), sent every control tick (500 Hz).</description>
      <field type="uint8_t" name="target_system">System ID of the flight controller.</field>
      <field type="uint8_t" name="target_component">Component ID of the flight controller.</field>
      <field type="uint32_t" name="sample_time_us" units="us">sample_time_us of the DSAM_SENSOR frame this command was computed from (flight controller clock, microseconds since its boot, wraps at 2^32).</field>
      <field type="float[2]" name="joint_pos_cmd_rad" units="rad">Commanded joint angles [eta1, eta2] in rad.</field>
    </message>
    <message id="28402" name="DSAM_SENSOR">
      <description>Compact high-rate sensor frame, flight controller to companion (500 Hz): one IMU sample with the rotor speeds and joint angles latched at the same instant.</description>
      <field type="uint32_t" name="sample_time_us" units="us">Sample time of the IMU measurement, flight controller clock, microseconds since its boot; wraps at 2^32 (71.6 min) and is unwrapped by the receiver.</field>
      <field type="float[3]" name="gyro_body_rad_s" units="rad/s">Angular rate of the base in body frame B (FLU), rad/s.</field>
      <field type="float[3]" name="specific_force_body_m_s2" units="m/s/s">Accelerometer specific force (acceleration minus gravity) in body frame B (FLU), m/s^2; about +9.81 on z at rest.</field>
      <field type="uint16_t[4]" name="rotor_speed_decirad_s" units="drad/s">Measured rotor speeds, rotors 1..4, in units of 0.1 rad/s (omega_rad_s = value / 10). The unit "drad/s" (0.1 rad/s) is not in MAVLink's strict unit list, which has no 0.1 rad/s unit; see the note at the top of dsam.xml.</field>
      <field type="float[2]" name="joint_angle_rad" units="rad">Measured joint angles [eta1, eta2] in rad.</field>
      <field type="uint8_t" name="status_flags" enum="DSAM_SENSOR_FLAGS" display="bitmask">Status bits (DSAM_SENSOR_FLAGS).</field>
    </message>
    <message id="28403" name="DSAM_CONTROLLER_STATUS">
      <description>Compact controller status, companion to flight controller and ground station, low rate (10 Hz).</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Companion time since its start, ms.</field>
      <field type="uint8_t" name="state" enum="DSAM_COMPANION_STATE">State of the companion's flight state machine.</field>
      <field type="uint16_t" name="failsafe_flags" enum="DSAM_FAILSAFE_FLAGS" display="bitmask">Active failsafe causes.</field>
      <field type="float" name="ee_pos_err_m" units="m">Norm of the end-effector position error (reference minus estimate), m.</field>
      <field type="float" name="tick_latency_ms" units="ms">Latency of the last control tick (sensor frame in to command out), ms.</field>
      <field type="float" name="nmpc_solve_ms" units="ms">Duration of the last NMPC solve, ms.</field>
      <field type="uint16_t" name="deadline_misses">Control ticks that missed their deadline since start.</field>
      <extensions/>
      <field type="uint16_t" name="ekf_rejected_poses">Mocap poses the estimator rejected since start (gated and re-anchored; saturates at 65535).</field>
      <field type="uint16_t" name="ekf_reanchors">Times the estimator re-anchored on the mocap since start (saturates at 65535).</field>
      <field type="float" name="ekf_nis_mean">Mean normalised innovation squared of the estimator's window of mocap poses (6 when consistent; NaN until the window is full).</field>
    </message>
  </messages>
</mavlink>
