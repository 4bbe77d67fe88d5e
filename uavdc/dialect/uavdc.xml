<?xml version="1.0"?>
<!-- uavdc dialect (docs/mavlink.md): common.xml plus two payload messages. Ids and fields are fixed. -->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <messages>
    <message id="62100" name="JAMMER_BEARING">
      <description>Bearing from the vehicle to a jamming emitter, measured by a direction-finding payload.</description>
      <field type="uint64_t" name="time_usec" units="us">Timestamp (time since system boot).</field>
      <field type="uint8_t" name="jammer_id">Jammer index (0-based, mission order).</field>
      <field type="float" name="bearing_deg" units="deg">Azimuth from north, clockwise, 0..360, vehicle to emitter; NaN if not measured (an RSSI-only receiver).</field>
      <field type="float" name="elevation_deg" units="deg">Elevation above horizontal; NaN if not measured.</field>
      <field type="float" name="stddev_deg" units="deg">1-sigma bearing uncertainty; NaN without a bearing.</field>
      <field type="float" name="power_dbm" units="dBm">Received jammer power; NaN if not measured.</field>
    </message>
    <message id="62101" name="SENSOR_LINK">
      <description>State of the data link to a ground sensor node.</description>
      <field type="uint64_t" name="time_usec" units="us">Timestamp (time since system boot).</field>
      <field type="uint8_t" name="sensor_id">Sensor index (0-based, mission order).</field>
      <field type="float" name="sinr_db" units="dB">Instantaneous SINR at the receiver.</field>
      <field type="float" name="rate_bps" units="bit/s">Achieved rate; 0 while below the minimum rate.</field>
      <field type="uint32_t" name="bits_received" units="bit">Cumulative bits received from this sensor.</field>
      <field type="uint32_t" name="bits_required" units="bit">Bits the mission requires from this sensor.</field>
    </message>
  </messages>
</mavlink>
