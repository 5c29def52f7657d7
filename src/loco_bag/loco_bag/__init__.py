"""ROS-free rosbag2 and message I/O: type store, CDR codecs, bag writer and column reader."""
