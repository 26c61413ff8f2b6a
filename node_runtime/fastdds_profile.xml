<?xml version="1.0" encoding="UTF-8" ?>
<!-- The Fast DDS profile of the stack's processes (node_runtime.process.fast_discovery): 20 initial participant
     announcements 100 ms apart (Fast DDS: 5), so a participant that missed the first ones is matched within the
     first 2 s instead of at the next periodic announcement 3 s later. Nothing else differs from the defaults. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="cogol_fast_discovery" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <initialAnnouncements><count>20</count><period><sec>0</sec><nanosec>100000000</nanosec></period></initialAnnouncements>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
