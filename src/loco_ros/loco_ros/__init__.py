"""ROS-side code shared by the graph's nodes: helpers, QoS, CDR and bag types, recorder, container."""
