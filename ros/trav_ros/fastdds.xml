<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile of trav-ros: a 32 MiB shared-memory segment, so that whole LiDAR clouds
     (2 MB and more) published with best-effort (SensorDataQoS) reach other processes on this
     machine; with the default segment they are lost. It is the publisher's segment that must
     hold a message: give the LiDAR driver the same file (FASTDDS_DEFAULT_PROFILES_FILE, path
     from `trav-ros profile`). UDPv4 stays for discovery and other hosts. -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>shm_large</transport_id>
        <type>SHM</type>
        <segment_size>33554432</segment_size>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>udp_local</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="trav_large_data" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>shm_large</transport_id>
          <transport_id>udp_local</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
