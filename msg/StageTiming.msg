# Durations of the processing stages of one input (e.g. one point cloud).
Header header
string node
int32 message_id
string[] stages
float64[] ms
