<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for the emps_control nodes: UDPv4 only, no shared-memory transport.

  Why: with Fast DDS's shared-memory transport (2.14, the default next to UDP), a peer killed
  (SIGKILL) while it holds the interprocess mutex of its shared-memory port leaves that mutex
  locked, and every writer that pushes a sample to it blocks for good in rcl_publish ->
  SharedMemTransport::push_discard -> interprocess_mutex::lock (issue #12: plant_sim frozen
  for over 200 s after a controller was killed). Over UDP a dead peer only costs the
  datagrams sent to it. Discovery stays on localhost (ROS_AUTOMATIC_DISCOVERY_RANGE).

  Discovery and data stay on 127.0.0.1 (the interface white list and the initial peer).
  rmw_fastrtps replaces a profile's transports by its own (shared memory and UDP) when
  ROS_AUTOMATIC_DISCOVERY_RANGE is LOCALHOST, so the range must be SYSTEM_DEFAULT with it.

  Applied by emps_control.launching.ros_env (tests, demo, benchmarks); for `ros2 run`:
      export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix emps_control)/share/emps_control/config/fastdds_udp.xml
      export ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>emps_udpv4</transport_id>
      <type>UDPv4</type>
      <!-- the initial peer 127.0.0.1 stands for the participants 0..31 of the domain (Fast
           DDS's default 4 leaves a 6th participant, a second drive, undiscovered) -->
      <maxInitialPeersRange>32</maxInitialPeersRange>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="emps_udp_only" is_default_profile="true">
    <rtps>
      <builtin>
        <initialPeersList>
          <locator>
            <udpv4>
              <address>127.0.0.1</address>
            </udpv4>
          </locator>
        </initialPeersList>
      </builtin>
      <userTransports>
        <transport_id>emps_udpv4</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
  <!-- Every writer's heartbeat every 20 ms (Fast DDS default: 3 s). A reliable reader
       acknowledges when a heartbeat asks, and the lockstep plant waits every 500 samples
       until its readers have acknowledged all it sent (ACK_PACE): with 3 s each wait ran into
       its 1 s limit: 2/3 of emps_demo's wall time (README, "make demo"). -->
  <data_writer profile_name="emps_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>20000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
