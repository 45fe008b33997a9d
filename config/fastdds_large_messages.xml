<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS (ROS 2 Jazzy, rmw_fastrtps_cpp) profile for large image messages on one host.

  Fast DDS sends a message over shared memory only if it fits the SHM segment, 512 KiB by
  default: a 1024x512 rgb8 panorama (1.5 MB) or anything larger goes over UDP fragments
  instead, where one lost fragment loses the frame. This profile gives every participant a
  256 MiB segment (3840x1920 rgb8 is 22 MB: room for ~11 messages in flight) and UDP socket
  buffers of 4 MiB (the usual net.core.rmem_max / wmem_max; raise those to go higher).

  Use it in EVERY process of the stream (camera driver or bag player, and the node):
      export FASTRTPS_DEFAULT_PROFILES_FILE=/path/to/panoimager_ros/config/fastdds_large_messages.xml
  See README.md ("Real camera streams") for how to check that frames arrive.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>panoimager_shm_large</transport_id>
      <type>SHM</type>
      <segment_size>268435456</segment_size>
      <maxMessageSize>268435456</maxMessageSize>
      <port_queue_capacity>512</port_queue_capacity>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>panoimager_udp</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>

  <participant profile_name="panoimager_large_messages" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>panoimager_shm_large</transport_id>
        <transport_id>panoimager_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <sendSocketBufferSize>4194304</sendSocketBufferSize>
      <listenSocketBufferSize>4194304</listenSocketBufferSize>
    </rtps>
  </participant>
</profiles>
