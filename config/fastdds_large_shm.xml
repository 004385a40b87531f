<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile for camera images on one host: a 64 MiB shared-memory segment, so that
  whole frames (a 1920x1080 rgb8 Image is 6 MiB) go through shared memory instead of being
  cut into UDP fragments that a busy receiver can lose (reliable topics then wait for a
  heartbeat to resend them). UDPv4 stays available for other hosts. Use it for the camera
  driver and the node alike:
    export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix clip_state_recognition)/share/clip_state_recognition/config/fastdds_large_shm.xml
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>large_shm</transport_id>
      <type>SHM</type>
      <segment_size>67108864</segment_size>
      <maxMessageSize>67108864</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="large_shm_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>large_shm</transport_id>
        <transport_id>udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
