<?xml version="1.0" encoding="UTF-8" ?>
<!--
  ballplate's Fast DDS profile for the process of a real-time loop (the simulator in real time, the
  XM430 driver, the emulated plate): fastdds_loopback.xml without the shared-memory transport, so
  UDP on 127.0.0.1 only. Why: a reader process stopped while it holds a shared-memory port's lock
  (SIGSTOP, swapped out, descheduled on a loaded machine) blocks every writer pushing to that port
  until it runs again, and rclpy holds the GIL through publish(), so the writer's whole process
  stands still. A 0.6 s stall of one controller stopped the real-time simulator for 0.6 s once in
  a CI run; bench/bench_shm_stall.py measures it (docs/reliability.md, "A stalled reader"). A UDP
  datagram to a stopped reader is dropped at its full socket buffer instead, and the writer goes on.
  Everything else is the same as fastdds_loopback.xml (tests/test_dds_profiles.py holds them equal).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>ballplate_udp_loopback</transport_id>
        <type>UDPv4</type>
        <!-- the participants of one host a peer probes (rmw's LOCALHOST value) -->
        <maxInitialPeersRange>32</maxInitialPeersRange>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="ballplate_loopback_loop" is_default_profile="true">
      <rtps>
        <builtin>
          <!-- a unicast metatraffic locator and no multicast one: no multicast socket is created -->
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
        <userTransports>
          <transport_id>ballplate_udp_loopback</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
    <!-- Every writer's default (rmw sets the ROS QoS on top; these timings it leaves alone). A
         reliable sample that a reader missed (its shared-memory port full on a loaded machine) is
         repaired after the writer's next heartbeat: Fast DDS's default period is 3 s, which made a
         lockstep controller wait 2 s for a lost reference and answer zero torque (a CI failure of
         test_graph); 50 ms repairs it within a few control periods. Heartbeats go out only while
         a writer has samples not yet acknowledged. -->
    <data_writer profile_name="ballplate_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
