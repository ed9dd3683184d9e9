"""The ROS nodes: thin adapters (parameters, topics, services) over the ROS-free parts."""
