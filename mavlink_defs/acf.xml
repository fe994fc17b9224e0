<?xml version="1.0"?>
<!-- acf-bridge's MAVLink dialect: common.xml plus the estimator's diagnostics.
     Message ids 43100-43109 are reserved for this project; none of pymavlink's dialects
     (common, ardupilotmega, development, all, ...) use them. -->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <enums>
    <enum name="MAV_CMD">
      <entry value="43100" name="MAV_CMD_ACF_RESET_ESTIMATOR" hasLocation="false" isDestination="false">
        <description>Reset the acf-bridge's attitude estimator: it re-initialises from the next samples. Acknowledged with COMMAND_ACK.</description>
        <param index="1">Reserved (0).</param>
      </entry>
    </enum>
    <enum name="ACF_OBSERVER_STATE">
      <description>State of the ACF's accelerometer-norm observer (Suh's test, thesis (5.2)-(5.5)).</description>
      <entry value="0" name="ACF_OBSERVER_STATE_UNINITIALISED">
        <description>The estimator has not yet seen a usable sample.</description>
      </entry>
      <entry value="1" name="ACF_OBSERVER_STATE_NOMINAL">
        <description>The accelerometer norm matches gravity: the accelerometer corrects the attitude.</description>
      </entry>
      <entry value="2" name="ACF_OBSERVER_STATE_DISTURBED">
        <description>External acceleration detected: the accelerometer correction is cut back, the gyro carries the estimate.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="43100" name="ACF_STATUS">
      <description>Diagnostics of the attitude estimator running on the acf-bridge, sent at a low rate (1 Hz by default).</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Timestamp (time since the bridge started).</field>
      <field type="uint8_t" name="observer_state" enum="ACF_OBSERVER_STATE">State of the accelerometer-norm observer.</field>
      <field type="uint8_t" name="external_acceleration_flag">1 while the observer flags external acceleration, else 0.</field>
      <field type="float" name="external_acceleration" units="m/s/s">Observer residual: the specific force the attitude does not explain (the accelerometer's deviation from gravity; acf-plus: the free acceleration's norm), as the estimator reports it.</field>
      <field type="int8_t" name="gimbal_branch">Branch of the roll computation: 0 ordinary (2.11), +1 / -1 the near +/-90 deg pitch formula (2.16); 0 for estimators without the switch.</field>
      <field type="float[3]" name="gyro_bias" units="rad/s">Gyroscope bias estimate, FRD body axes x, y, z.</field>
      <field type="uint32_t" name="samples_received">Sensor samples received since the bridge started.</field>
      <field type="uint32_t" name="samples_missing">Sensor samples missing (per the device's packet counter) since the bridge started.</field>
      <field type="uint16_t" name="gap_events">Number of gaps in the sample stream since the bridge started.</field>
      <field type="uint32_t" name="rejected_unsigned">Incoming PARAM_SET / COMMAND_LONG ignored because signing is on and they were not signed with the key.</field>
      <extensions/>
      <field type="uint8_t" name="at_rest">1 while the estimator detects rest (acf-plus: the gyro bias is learnt fast), else 0; 0 for estimators without rest detection.</field>
      <field type="uint8_t" name="mag_disturbed">1 while the magnetic field is rejected as disturbed (the heading runs on the gyro), else 0; 0 for estimators without the test.</field>
      <field type="float" name="gyro_bias_sd" units="rad/s">Uncertainty (1 sigma) of the gyroscope bias estimate; NaN for estimators that give none.</field>
    </message>
  </messages>
</mavlink>
