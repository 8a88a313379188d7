# A planning request as recorded (/tocsd/request): the fields of PlanMotion's request / the action goal,
# plus the id the node gave the plan. A plain message type (not a service's embedded request), so that
# every MCAP / rosbag2 reader decodes it.
string plan_id
string robot
Environment environment
TaskGoal goal
PlannerOptions options
