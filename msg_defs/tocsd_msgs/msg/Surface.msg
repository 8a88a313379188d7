# A rectangular, planar contact surface in the world frame.
string name
# Centre of the rectangle [m].
geometry_msgs/Point origin
# Outward unit normal of the surface.
geometry_msgs/Vector3 normal
# In-plane unit direction of the first half-length; the second in-plane
# direction is normal x axis_u.
geometry_msgs/Vector3 axis_u
# Half extents along axis_u and along normal x axis_u [m].
float64 half_length_u
float64 half_length_v
# Coulomb friction coefficient.
float64 friction
# Thickness [m]: 0 = a half-space (nothing goes below the surface where its patch covers; today's
# semantics); > 0 = a solid, the patch extruded by this depth against the normal (a rail, a slab).
float64 thickness
# End effectors allowed to touch this surface; empty means all of them.
string[] allowed_end_effectors
# What the surface is (e.g. ground, rail, wall; "" = none). With allowed_end_effectors empty, a surface
# with a kind admits the end-effectors whose robot description lists the kind (surface_kinds).
string kind
