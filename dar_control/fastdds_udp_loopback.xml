<?xml version="1.0" encoding="UTF-8" ?>
<!--
  dar_aifo: the control loop's user data over UDP on 127.0.0.1 instead of
  Fast DDS's shared-memory transport (docs/topics.md, "DDS transport").

  Why: with SHM, a reader process that stops running (a recorder starved by
  the SCHED_FIFO loop, a process frozen for 0.5 s) makes every writer to it
  stall: its port's health check sleeps 333 ms (SharedMemGlobal.hpp,
  port_wait_timeout_ms = healthy_check_timeout_ms / 3) in the writer's DDS
  threads while they hold the participant's send lock, so every topic of that
  process stops (eProsima/Fast-DDS#6535). Over UDP a stalled reader only
  drops datagrams (repaired by the reliable protocol); its writers never wait.

  Used by every node of a dar-sim session (FASTRTPS_DEFAULT_PROFILES_FILE,
  unless already set). For ros2 run / ros2 launch and for every tool that
  subscribes to the loop (ros2 topic echo, rqt, ros2 bag): export the same
  variable, `export FASTRTPS_DEFAULT_PROFILES_FILE=$(python3 -m dar_control.dds)`;
  a reader without it offers SHM and is reached over SHM.

  Only the user-data locators change: discovery stays as
  ROS_AUTOMATIC_DISCOVERY_RANGE sets it (LOCALHOST: initial peer 127.0.0.1,
  no multicast); the data locator announced is 127.0.0.1, so only local
  peers send to it (Fast DDS binds its UDP sockets to every interface).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="dar_aifo_udp_loopback" is_default_profile="true">
    <rtps>
      <defaultUnicastLocatorList>
        <locator>
          <udpv4>
            <address>127.0.0.1</address>
          </udpv4>
        </locator>
      </defaultUnicastLocatorList>
    </rtps>
  </participant>
</profiles>
