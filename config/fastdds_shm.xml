<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of the edcc_ros graph (docs/performance.md): user data between processes on
  this host goes through shared memory; UDPv4 on 127.0.0.1 only carries discovery (the
  LOCALHOST discovery range) and is the fallback. run_experiment and bench_loop select it with
  FASTRTPS_DEFAULT_PROFILES_FILE unless that is already set. Data sharing (zero copy) is not
  used: it needs bounded (plain) types and sensor_msgs/JointState has unbounded sequences.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>edcc_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>edcc_udp_localhost</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="edcc_ros_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>edcc_shm</transport_id>
          <transport_id>edcc_udp_localhost</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <!--
          Every participant announces itself every 0.5 s instead of Fast DDS's 3 s: a node that
          starts after its peers' initial announcements is often matched only at their next
          periodic one, and a one-process-per-node run of 0.3 s took 9.2-9.8 s from start to
          end with 3 s, 3.9-5.0 s with 0.5 s (docs/performance.md, "Fast DDS transport").
        -->
        <builtin>
          <discovery_config>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>500000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <!--
      Every writer heartbeats every 50 ms instead of Fast DDS's 3 s: what a stalled reliable
      reader (the recorder on a loaded machine) lost while its shared-memory port was full is
      repaired only after a heartbeat, and a node waits 2 s at the end of a run for its
      observers' acknowledgements (test/test_dds_profile.py).
    -->
    <data_writer profile_name="edcc_ros_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>50000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
