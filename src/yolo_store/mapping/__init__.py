"""2D boxes to 3D (lifting), fusion into objects, the existence filter, queries, markers, the ROS-free object map."""
