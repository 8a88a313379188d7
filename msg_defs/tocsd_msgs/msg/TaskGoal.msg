# Desired displacement of the floating base over the motion, in the world frame [m].
geometry_msgs/Vector3 base_displacement
# If true, the final whole-body posture is constrained to the nominal one
# (shifted by base_displacement); otherwise only the base position is.
bool constrain_full_posture
