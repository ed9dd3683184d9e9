# All 3D boxes computed from one point cloud.
std_msgs/Header header
int32 message_id
pom_msg[] msgs
