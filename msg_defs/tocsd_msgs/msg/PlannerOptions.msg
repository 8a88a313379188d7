# Planner settings. A zero value (or false) means "use the configured default".
uint32 population_size
uint32 elites
uint32 max_iterations
# Number of free (optimised) contact phases (custom surfaces: 0 = derived from the task).
uint32 free_phases
# Iteration limit of each trajectory-optimisation solve.
uint32 max_solver_iterations
# Parallel evaluation workers.
uint32 workers
# If use_seed is true, `seed` seeds the random generator (reproducible runs).
bool use_seed
uint64 seed
# Wall-clock limit for the whole planning run [s].
float64 time_limit
# What the search optimises: "feasibility" (stop at the first feasible plan), "min_time" (shortest
# total duration) or "min_effort" (least integrated squared joint torque); the last two run all CEM
# iterations or until time_limit, keeping the best feasible plan so far. "" = the scenario's.
string objective
# Initial duration guess of a free phase [s]; 0 = the scenario's (custom surfaces: derived from the robot).
float64 phase_duration
# Which sampled phases the search draws again before solving them: "contacts" (stances whose contacts
# cannot carry the weight, flights longer than the robot can jump), "all" (also every flight: a climb
# between walls) or "off". "" = the scenario's.
string weight_bearing_phases
# Longest base displacement one search plans [m]: a longer task is planned as equal segments, each
# searched from the last one's end state and joined into one plan. 0 = the scenario's (chimney: 1 m,
# every other preset: one search); < 0 = always one search.
float64 segment_length
