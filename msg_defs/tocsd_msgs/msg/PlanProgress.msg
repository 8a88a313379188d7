# Progress of one planning run, published after every evaluated candidate (and per CEM iteration).
string plan_id
uint32 iteration
# Candidate schedules evaluated so far.
uint32 evaluated
# Constraint violations of the best candidate so far (-1 = none evaluated yet).
int32 best_violations
float64 best_fitness
bool feasible_found
# Seconds since the run started.
float64 elapsed
ContactPhase[] best_contact_sequence
# The run's objective (PlannerOptions.objective) and the objective value of the plan kept so far:
# feasibility: its violations; min_time: its total duration [s]; min_effort: its integrated squared
# joint torque [N^2 m^2 s]. -1 = none yet (min_time / min_effort: no feasible plan yet).
string objective
float64 best_objective
# What the run is doing: "compiling" (building the robot's derivatives, once a machine: minutes of gcc
# for Talos, not counted against the time limit), "searching" (evaluating candidates) or "continuing"
# (the search ended without a feasible plan: its best candidate, a near miss, is optimised on).
string stage
# A task planned in segments (PlannerOptions.segment_length): the segment being planned, 1-based, of
# `segments` (1 of 1 otherwise). iteration, best_* and best_contact_sequence are that segment's.
uint32 segment
uint32 segments
