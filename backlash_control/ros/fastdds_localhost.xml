<?xml version="1.0" encoding="UTF-8" ?>
<!-- backlash_control's Fast DDS participant profile, used when discovery is kept to this host
     (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, the package's default) and the user names no
     profile of their own (FASTRTPS_DEFAULT_PROFILES_FILE). See backlash_control/ros/dds.py. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <!-- UDP on the loopback interface only: no shared memory (a participant killed while holding
         its port mutex blocks the others' publishers), and nothing bound to another interface -->
    <transport_descriptor>
      <transport_id>backlash_loopback_udp</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="backlash_control_localhost" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>backlash_loopback_udp</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <discovery_config>
          <!-- a participant that starts while another is busy misses a short burst of
               announcements and then waits for the next periodic one (3 s by default) -->
          <initialAnnouncements>
            <count>20</count>
            <period><nanosec>50000000</nanosec></period>
          </initialAnnouncements>
          <leaseAnnouncement><sec>1</sec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <!-- A reliable writer repairs a sample its reader dropped (a starved process's socket
       overflows) when its heartbeat asks the reader what it lacks: every 3 s by default, longer
       than a wall-clock run's recorder waits and than a test's window; 0.1 s here -->
  <data_writer profile_name="backlash_control_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
