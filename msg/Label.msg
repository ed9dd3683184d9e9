# Object class and detector confidence (same fields as tmc_vision_msgs/Label).
string name
float64 confidence
