# One fused object of the persistent object map.
uint32 id
# Majority label (confidence-weighted votes) and its share of the votes.
string label
float64 label_share
geometry_msgs/Point position
geometry_msgs/Vector3 size
# "cube", "sphere" or "cylinder"
string shape
float64 weight
# Existence belief in [0, 1] (1 for maps without negative evidence).
float64 belief
uint32 times_seen
time first_seen
time last_seen
bool removed
