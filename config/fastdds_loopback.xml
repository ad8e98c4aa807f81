<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of the launch scripts' default ("localhost"): every socket a node opens
  is on the loopback. rmw_fastrtps's own ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST only
  restricts discovery: its nodes still bind UDP sockets on 0.0.0.0 and the LAN address.
  Used with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT, so that the rmw leaves it alone.

  - UDPv4 on 127.0.0.1 only, and shared memory (the default transports, restricted).
  - No multicast: discovery is unicast to the initial peer 127.0.0.1, on the ports of
    participants 0-31 of the domain (maxInitialPeersRange); a node of this machine with
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (ros2 topic echo, a test) still finds them.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>afm_loopback_udp</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>afm_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="afm_stage_loopback" is_default_profile="true">
      <rtps>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports>
          <transport_id>afm_loopback_udp</transport_id>
          <transport_id>afm_shm</transport_id>
        </userTransports>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
