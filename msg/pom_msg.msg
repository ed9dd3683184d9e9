# One 3D object box in the map frame (persistent object map element).
std_msgs/Header header
uint32 element_id
Label label
# Centre of the 3D box in the map frame [m].
float64 x
float64 y
float64 z
# Box extents [m].
float64 lx
float64 ly
float64 lz
# The object's 2D detection box touched the image border: the object is seen in part
# (false in arrays stored before this field existed).
bool cut
