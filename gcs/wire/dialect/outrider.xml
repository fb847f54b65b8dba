<?xml version="1.0"?>
<!--
  Outrider's MAVLink dialect: common.xml plus the messages of the UAV sensor payload
  (a MAV_COMP_ID_ONBOARD_COMPUTER component on each UAV; on a real vehicle a companion
  computer sends the same messages).

  Message ids: MAVLink reserves no range for private dialects; these ids (59100-59109) are
  unused by every dialect of all.xml (pymavlink 2.4.50) and lie away from the range the
  MAVLink project hands out next (52100 and up). tests/sim/test_mavlink_dialect.py checks that
  they stay clear of all.xml.

  The generated Python module (outrider.py, beside this file) is produced by
  `python -m sim.dialect` (pymavlink's mavgen) and committed; a test regenerates it and diffs.
-->
<mavlink>
  <include>common.xml</include>
  <messages>
    <message id="59100" name="OUTRIDER_THREAT_DETECTION">
      <description>A threat zone seen by the payload's sensor (its footprint covered the zone's centre). Sent when the zone is first seen and again for every footprint that still covers it, so a lost message is repeated.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Timestamp (time since system boot) of the footprint that saw the zone.</field>
      <field type="uint32_t" name="detection_seq">Sequence number of this detection message, counted per payload from boot (a gap means a lost message).</field>
      <field type="uint32_t" name="threat_id">Identifier of the threat zone (stable across detections and UAVs).</field>
      <field type="int32_t" name="lat" units="degE7">Latitude of the zone's centre (WGS84).</field>
      <field type="int32_t" name="lon" units="degE7">Longitude of the zone's centre (WGS84).</field>
      <field type="float" name="radius" units="m">Radius of the zone.</field>
      <field type="float" name="multiplier">Factor k >= 1 on the exposure rate inside the zone.</field>
      <field type="float" name="confidence">Confidence of the detection, 0..1 (1: noise-free sensing).</field>
    </message>
    <message id="59101" name="OUTRIDER_FOOTPRINT">
      <description>One observation of the payload's sensor: a nadir disc under the UAV. Sent every sensor period while the UAV is airborne.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Timestamp (time since system boot) of the observation.</field>
      <field type="uint32_t" name="footprint_seq">Sequence number of this footprint, counted per payload from boot.</field>
      <field type="int32_t" name="lat" units="degE7">Latitude of the footprint's centre (the point under the sensor, WGS84).</field>
      <field type="int32_t" name="lon" units="degE7">Longitude of the footprint's centre (WGS84).</field>
      <field type="float" name="alt" units="m">Altitude of the sensor above home.</field>
      <field type="float" name="radius" units="m">Radius of the observed disc.</field>
      <field type="float" name="quality">Detection probability of this observation, 0..1 (1: noise-free sensing).</field>
      <field type="float" name="mean_log_rate">Mean observed base exposure log-rate ln(lambda / (1/s)) over the disc; NaN if not measured.</field>
      <field type="uint8_t" name="n_detections">Number of OUTRIDER_THREAT_DETECTION messages sent for this footprint.</field>
      <field type="uint8_t" name="rate_chunks">Number of OUTRIDER_FOOTPRINT_RATES messages that carry this footprint's observed log-rates (0: none).</field>
    </message>
    <message id="59102" name="OUTRIDER_FOOTPRINT_RATES">
      <description>Part of the observed base exposure log-rates of one footprint, per cell of the mission grid: the cells of the window rows row0..row0+rows-1, cols col0..col0+cols-1 in row-major order, starting at cell index first; the footprint's disc is the receiver's to apply.</description>
      <field type="uint32_t" name="footprint_seq">footprint_seq of the OUTRIDER_FOOTPRINT these rates belong to.</field>
      <field type="uint16_t" name="row0">Grid row of the window's first (northern) row.</field>
      <field type="uint16_t" name="col0">Grid column of the window's first (western) column.</field>
      <field type="uint8_t" name="rows">Number of rows in the window.</field>
      <field type="uint8_t" name="cols">Number of columns in the window.</field>
      <field type="uint16_t" name="first">Row-major index in the window of values[0].</field>
      <field type="uint8_t" name="count">Number of valid entries in values.</field>
      <field type="uint8_t" name="chunk">Index of this message among the footprint's rate_chunks.</field>
      <field type="int16_t[112]" name="values">Observed log-rate ln(lambda / (1/s)) times 1000, rounded; INT16_MAX where not observed.</field>
    </message>
  </messages>
</mavlink>
