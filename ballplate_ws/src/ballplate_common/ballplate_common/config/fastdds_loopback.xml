<?xml version="1.0" encoding="UTF-8" ?>
<!--
  ballplate's default Fast DDS profile: every participant talks over shared memory and UDP on
  127.0.0.1 only, and finds its peers on this host only (docs/reliability.md, "Network").

  scripts/env.sh loads it (FASTRTPS_DEFAULT_PROFILES_FILE) together with
  ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT, so that the rmw takes its discovery from this file.
  Why not LOCALHOST: with LOCALHOST, rmw_fastrtps (8.4.3, Jazzy) appends a UDPv4 transport of its
  own without an interface allowlist to whatever a profile declares, and that transport opens
  sockets on 0.0.0.0 and on every external address. This file does what LOCALHOST does
  (no multicast, 127.0.0.1 as the initial peer, up to 32 participants probed) with the allowlist.
  No defaultUnicastLocatorList: naming a UDP locator there announces only it, and user data
  between processes then went over UDP instead of shared memory (a 4 s stream of 320x240 frames:
  2370 UDP datagrams and 36 receive-buffer drops, against 603 and 0 without it).
  ballplate_common.netguard checks at every node's start that it took effect.

  Opening the graph to a LAN is a deliberate act: BALLPLATE_DDS_OPEN=1 (docs/reliability.md).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>ballplate_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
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
    <participant profile_name="ballplate_loopback" is_default_profile="true">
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
          <transport_id>ballplate_shm</transport_id>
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
