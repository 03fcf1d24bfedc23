<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS confined to this machine: one UDPv4 transport on 127.0.0.1 only, no built-in
     transports (no shared memory, no multicast, no other interface), discovery by unicast to
     127.0.0.1. ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST alone still binds every interface.
     topnav/ros2/environment.py points FASTDDS_DEFAULT_PROFILES_FILE here. -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>topnav_loopback_udp</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="topnav_loopback" is_default_profile="true">
      <rtps>
        <userTransports><transport_id>topnav_loopback_udp</transport_id></userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
        <defaultUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </defaultUnicastLocatorList>
      </rtps>
    </participant>
  </profiles>
</dds>
