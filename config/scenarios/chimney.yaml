# Chimney (paper Sec. V-B): jump from the ground onto two walls and climb dz (default 1 m) using
# hands and feet pushing against the walls. Only the base position is prescribed at the end.
robot: talos
environment: chimney
goal:
  base_displacement: [0.0, 0.0, 1.0]
  constrain_full_posture: false
# The jump's flight and landing get the paper's step (0.05 s) at most: at the uniform 0.067 s, the base
# force residual's odd part between the nodes reached 0.13-0.14 m g there (core/trajopt.intervals_for).
leading_phases:
  - {end_effectors: [left_foot, right_foot], duration: 0.5, surfaces: {left_foot: ground, right_foot: ground}}
  - {end_effectors: [], duration: 0.2, max_step: 0.05}
  - end_effectors: [left_foot, right_foot, left_hand, right_hand]
    duration: 0.2
    max_step: 0.05
    surfaces: {left_foot: left_wall, right_foot: right_wall, left_hand: left_wall, right_hand: right_wall}
trailing_phases:
  - end_effectors: [left_foot, right_foot, left_hand, right_hand]
    duration: 0.2
search:
  population_size: 8
  elites: 4
  max_iterations: 5
  # A climb longer than 1 m is planned in equal segments of at most 1 m, each from the last one's end
  # (core/composition.py): one search ordering more phases did not find a 3 m climb (8 free phases: 0 of 3
  # seeds, 1 560-1 780 violated rows left; 20: seed 1's 40 candidates 3 046 rows or more short), while
  # 1 m with 8 was feasible for 10 of 10.
  segment_length: 1.0
  # Sized from one segment (core/sizing.py): 2 (n + 1) phases for n = ceil(dz / (0.35 leg lengths)) swings
  # of each limb; 8 for 1 m (the authors' value: each limb of the ten feasible 1 m plans moved 2-3 times).
  free_phases: null
  rise_per_swing: 0.35
  initial_log_duration: -1.1   # 0.3 s
  log_duration_bounds: [-1.6, -0.69]   # 0.2 .. 0.5 s
  initial_sigma: 1.0
  min_prob: 0.05
  allowed_codes: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14]
  # between the walls a phase that cannot carry the weight (a flight, one limb, two on one wall) is a
  # fall: such a phase is drawn again (core/stances.py)
  weight_bearing_phases: all
trajopt:
  # Between the walls a candidate converges slowly: a three-limb climb of 1 m (each limb moved twice,
  # 0.3 s phases) went from a largest violation of 12 to 3.6 by iterate 30 (0.70 x in the last ten, so
  # the default check at 30 cut it), under 1 by 50, and was feasible, between the nodes too, at 191;
  # its violation count stayed above 900 rows until iterate 100. A candidate that never converges is
  # still far from feasible at 60 (largest 4.7 after 60 and 1.7 after 120; seed 1's best, 1 240 rows
  # throughout). The paper's 60 iterations would judge both alike.
  max_solver_iterations: 200
  progress_check_iteration: 60
