# Parameters of the tocsd_planner node (tocsd_ros/ros/planner_node.py). The node loads this file
# itself when started without --ros-args --params-file; -p name:=value overrides single values.
tocsd_planner:
  ros__parameters:
    default_robot: talos          # used when a request's robot is ""
    workers: 0                    # size of the worker pool (kept for the node's lifetime); 0 = one per core
    executor: process             # process | serial | dask
    scheduler_address: ""         # dask scheduler (executor: dask); "" = a local cluster on 127.0.0.1
    recording_dir: ""             # "" = $ROS_HOME/tocsd_plans, or ~/.ros/tocsd_plans without ROS_HOME
    queue_policy: reject          # reject: a request while busy gets BUSY; queue: it waits its turn
    max_queue: 4                  # queue policy: requests that may wait; BUSY beyond
    # Default planner options for requests leaving them 0; 0 here = the scenario's value.
    population_size: 0
    elites: 0
    max_iterations: 0
    free_phases: 0
    max_solver_iterations: 0
    time_limit: 0.0               # seconds
