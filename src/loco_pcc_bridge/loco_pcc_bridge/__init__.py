"""PCC bridge: TRDP-format process-data link between a PCC and the loco-slip ROS 2 graph."""
