<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS defaults for the loco graph (FASTRTPS_DEFAULT_PROFILES_FILE, set by loco_launch.runtime).
     ROS QoS (reliability, durability, history, depth) still comes from the nodes (loco_ros.qos);
     this only sets what ROS QoS cannot: how soon a reliable writer announces what it has sent.
     Fast DDS's default heartbeat period is 3 s: a sample a loaded subscriber missed at the end
     of a stream (its shared-memory port full while it was descheduled) would be repaired only
     then. 50 ms repairs it within a few periods of the recorder's drain. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
    <profiles>
        <data_writer profile_name="loco_default_writer" is_default_profile="true">
            <times>
                <heartbeatPeriod>
                    <sec>0</sec>
                    <nanosec>50000000</nanosec>
                </heartbeatPeriod>
            </times>
        </data_writer>
    </profiles>
</dds>
