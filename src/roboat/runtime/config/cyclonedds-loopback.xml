<?xml version="1.0" encoding="UTF-8"?>
<!-- roboat's default Cyclone DDS configuration: loopback only, no multicast.
     Discovery is unicast to 127.0.0.1, so it works in containers and CI without a
     multicast-capable interface. Set CYCLONEDDS_URI to use your own configuration
     (e.g. the boat's network interface) instead of this file. -->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain Id="any">
    <General>
      <Interfaces>
        <NetworkInterface address="127.0.0.1"/>
      </Interfaces>
      <AllowMulticast>false</AllowMulticast>
    </General>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>40</MaxAutoParticipantIndex>
      <Peers>
        <Peer address="127.0.0.1"/>
      </Peers>
    </Discovery>
  </Domain>
</CycloneDDS>
