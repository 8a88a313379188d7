# The contact schedule of a planned motion (published next to its trajectories).
# header.stamp is the plan's start time; phases run back to back from it.
std_msgs/Header header
string plan_id
ContactPhase[] phases
