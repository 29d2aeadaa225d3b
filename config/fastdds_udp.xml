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
      export RMW_FASTRTPS_PUBLICATION_MODE=AUTO   # the publish modes below (else all synchronous)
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
  <!-- The per-sample diagnostics, sent only while someone (the recorder) subscribes, go out
       from Fast DDS's asynchronous thread instead of the loop's own (rmw_fastrtps picks a
       writer profile by the topic's name; RMW_FASTRTPS_PUBLICATION_MODE=AUTO makes it use
       the publish mode given here). Measured 2026-12-25, realtime 1 kHz at normal priority with
       the recorder, 8 pairs of 15-20 s windows taken in turn: deadline misses lower in 8 of 8,
       median 16.0 % -> 10.0 %; then with this file, on a noisier machine (21-45 % misses),
       lower in 2 of 3 pairs. A help, not a cure (goal: +1 point). Not for the loop topics: all writers asynchronous gave 25-27 %
       misses without a recorder, against 0.6-3 % synchronous. A drive in a namespace
       (/axis2/ground_truth) does not match these names and sends them synchronously. -->
  <data_writer profile_name="/ground_truth">
    <times><heartbeatPeriod><sec>0</sec><nanosec>20000000</nanosec></heartbeatPeriod></times>
    <publishMode><kind>ASYNCHRONOUS</kind></publishMode>
  </data_writer>
  <data_writer profile_name="/clock">
    <times><heartbeatPeriod><sec>0</sec><nanosec>20000000</nanosec></heartbeatPeriod></times>
    <publishMode><kind>ASYNCHRONOUS</kind></publishMode>
  </data_writer>
  <data_writer profile_name="/controller_state">
    <times><heartbeatPeriod><sec>0</sec><nanosec>20000000</nanosec></heartbeatPeriod></times>
    <publishMode><kind>ASYNCHRONOUS</kind></publishMode>
  </data_writer>
</profiles>
