# Planner settings. A zero value (or false) means "use the configured default".
uint32 population_size
uint32 elites
uint32 max_iterations
# Number of free (optimised) contact phases.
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
