# lfo parameters: every number of the scenario, units in comments.
# Parsed once by lfo/config.py into frozen dataclasses; unknown or missing keys are errors.

seed: 20211                 # root entropy of every random stream (numpy SeedSequence)

arena:                      # Robotarium testbed, metres
  x_min: -1.6
  x_max: 1.6
  y_min: -1.0
  y_max: 1.0

robot:                      # GRITSbot-like differential drive
  dt: 0.033                 # s, simulation time step
  v_max: 0.2                # m/s, max linear speed
  diameter: 0.11            # m; two centres closer than this is a collision
  wheel_radius: 0.016       # m
  base_length: 0.105        # m, distance between the wheels
  wheel_speed_max: 12.5     # rad/s, each wheel clipped to +-this (= v_max / wheel_radius)
  projection_distance: 0.05 # m, SI point = centre + d * heading (near-identity diffeomorphism)

barrier:                    # barrier certificates (QP, exact solver): pairs on the projected SI points,
                            # walls on the robot centres, plus the wheel limits (see README)
  gamma: 100.0              # 1/(m^6 s), pair constraint -2 dp.du <= gamma * h^3 while h >= 0
  recovery_rate: 2.0        # 1/s, and -2 dp.du <= recovery_rate * h once h < 0 (pushed inside by process
                            # noise): h returns to 0 at this rate (the cubic alone gives ~1e-3 m/s there)
  safety_radius: 0.22       # m between projected points: diameter + 2*projection_distance, so the
                            # robot centres stay >= one diameter apart whatever the headings
                            # (the Robotarium's SI example uses 0.17, which only guarantees 0.07 m)
  wall_gamma: 40.0          # 1/(m^2 s), wall constraint n.(dc/dt) <= wall_gamma * h^3 (c: robot centre)
  wall_margin: 0.065        # m, robot centre kept this far inside each wall (>= radius 0.055)

team:
  n_robots: 5               # defenders (expert and imitator teams alike)
  leader: 0                 # index of the leader robot (leader-follower and formations)

regions:                    # discs about c_B = (0, 0), metres
  r_B: 0.15                 # protected region B; an attacker inside it has breached
  r_r: 0.55                 # inner alarm radius
  r_R: 0.95                 # outer alarm radius (band (r_r, r_R]: star and wedge's situation)
  r_S: 0.95                 # intruders loiter farther than this from c_B (r_S >= r_R)
  s_margin: 0.1             # m, loitering region S keeps this far from the walls

intruders:
  n_intruders: 3
  capture_radius: 0.17      # m, eps_d: an attacker with a defender centre within this (<=) is thwarted
  speed_loiter: 0.04        # m/s
  speed_attack: 0.2         # m/s, straight at c_B
  speed_retreat: 0.25       # m/s, towards a uniform point of S
  loiter_step: 0.4          # m, loiter waypoints are drawn within this distance of the intruder
  attack_rate: 0.035        # 1/s, Poisson rate of attack initiations (needs a loitering intruder);
                            # lower: longer quiet spells (held chasers drift out) but smaller shares

controllers:                # the library L (docs/design.md section 3); gains in SI units
  si_speed_max: 0.2         # m/s, sat(): each robot's SI velocity norm is clipped to this
  formation_gain: 4.0       # 1/(m^2 s), distance-based formation term
  goal_gain: 1.0            # 1/s, leader (or centroid) to goal
  r_cp: 0.5                 # m, cyclic pursuit radius about c_B (0.3 was a closed fence: gap midline
                            # 0.176 m vs eps_d 0.17; at 0.5 the ring leaks unless F sets it up)
  pursuit_gain: 0.3         # 1/s, rotated pursuit term: rotation speed Omega = 2 k sin(pi/N); edge
                            # speed 2 k sin(pi/N) r_cp = 0.18 m/s must stay below si_speed_max
  radius_gain: 4.0          # 1/(m^2 s), Stuart-Landau regulation of the pentagon radius
  centre_gain: 1.0          # 1/s, centroid to c_B in cyclic pursuit
  delta_f: 0.25             # m, leader-follower chain spacing
  r_circle: 0.5             # m, circle formation radius (regular N-gon centred in B)
  wedge_spacing: 0.25       # m, distance between consecutive robots along a wedge wing
  wedge_half_angle: 35.0    # degrees, half opening of the wedge
  r_star: 0.25              # m, star arm length (leader at the centre)
  r_block: 0.85             # m, star/wedge goal: at most this far from c_B towards the intruders they
                            # see (those farther than r_r; all if none is)

expert:
  r_gather: 0.6             # m, team "gathered about B" when every robot is this close to c_B

noise:
  process_std: 0.0005       # m per step, v(k) on each robot centre (x, y)
  sigma_z: 0.01             # m, observation noise of the expert's positions z
  sigma_e: 0.003            # m, observation noise of the intruder positions e_hat
  dropout_rate: 0.0         # probability that a frame of z is missing (all robots at once)
  imitator_view: independent  # the imitator's e_hat: its own draw (independent) or the expert's (shared)

mission:
  n_missions: 50            # demonstration missions
  episodes_per_mission: 20  # a mission ends just before its (this + 1)-th attack initiation
  max_steps: 40000          # safety cap on the length of one mission (steps)

recording:                  # MCAP episodes (data/episodes)
  scene_every: 3            # steps between two Foxglove scene updates (3 -> 10 Hz); lfo channels every step

imm:                        # the IMM filter bank (label stage)
  motion_model: safety_filtered  # nominal: x + dt sat(f_j) (the paper's); safety_filtered: sat(f_j) through
                            # the barrier QP's pair rows (barrier: above), what the team actually runs
  process_std: 0.004        # m per step: model mismatch (wheel and wall rows, unicycle, state error) + v(k)
  stay_probability: 0.9     # Pi[i, i] = P(same controller next step); off-diagonal uniform (0.9 chosen
                            # on seed 1001 for the safety-filtered models, docs/inference.md; was 0.99)
  em_iterations: 0          # Baum-Welch re-estimations of Pi before labelling (0: off)
  batch_missions: 25        # missions filtered together (sorted by length, so little padding)

validation:                 # the paper's figure-4 experiment: random switching, no mission
  n_sequences: 12           # sequences per setting (the same ones in every setting of a sweep)
  duration_s: 60.0          # s per sequence
  switch_rate: 0.2          # 1/s, Poisson switching after the minimum sojourn
  min_sojourn_s: 3.0        # s, minimum sojourn of the timeline setting
  sweep_min_sojourn_s: [0.5, 1.0, 2.0, 4.0, 8.0]   # s
  sweep_sigma_z: [0.005, 0.01, 0.02, 0.04]         # m

train:                      # the imitator's policy Phi (paper section IV): an MLP over (x, e_hat)
  features: [team, intruders, intruder_distances]  # any of: team, intruders, intruder_distances, previous_controller
  sort_intruders: true      # order intruders by distance to c_B (F is symmetric in them)
  hidden: [32, 32]          # units per hidden layer (the paper: two layers of 32)
  activation: tanh          # tanh or relu
  # ~700k training rows at 33 Hz: neighbours are near-duplicates, so big batches lose little
  # information per step and an epoch costs mostly compute, not torch's per-step overhead;
  # the peak step size and the schedule were chosen on the validation loss only (docs/learning.md)
  learning_rate: 0.02       # Adam, the schedule's peak
  lr_schedule: cosine       # constant, or cosine (per step, from learning_rate to 0 over `epochs`)
  batch_size: 4096
  epochs: 20                # at most, and the cosine schedule's length; early stopping on the validation loss
  patience: 4               # epochs without validation-loss improvement before stopping
  validation_fraction: 0.15 # episodes for early stopping (split by episode)
  test_fraction: 0.15       # episodes held out for the reported accuracy, never used for any choice
  seed: 7

testbed:                    # the real Robotarium (lfo robotarium export/check/import; no pipeline stage reads it)
  base_length: 0.11         # m, wheel base of the Robotarium's current simulator source (V2); the released
                            # rps on PyPI (robotarium-python-simulator, what `check` runs) and robot.base_length:
                            # 0.105.  The exported experiment certifies its wheel rows at the larger one, which
                            # holds for both, and keeps |w| <= 2 v_max / 0.11 = 3.636 rad/s, the released rps's
                            # own angular clip.  Every other robot constant (dt, v_max, diameter, wheel radius,
                            # wheel limit, arena) equals robot: and arena: above (tested against rps's source)
  time_limit_s: 600.0       # s, longest experiment exported: not found in any public Robotarium source searched
                            # (rps prints the run's length, no limit); 10 minutes chosen as a conservative slot
  intruder_gain: 5.0        # 1/s, an intruder robot steers its SI point to its state-machine point e(k) at
                            # gain * distance (at most controllers.si_speed_max): lag 0.04 m at attack speed

evaluate:                   # closed loop: F, Phi_GT, Phi_IMM, Phi_RAND on the same evaluation missions
  n_missions: 12            # evaluation missions (seeds never used for demonstrations)
  episodes_per_mission: 20  # 12 x 20 = 240 episodes per policy (the paper: 120; 240 tightens the intervals)
  animation_mission: 0      # which evaluation mission the GIF shows (Phi_IMM's run)
  animation_seconds: 40.0   # s of simulated time in the GIF
  animation_every: 6        # steps per GIF frame
  bootstrap_samples: 10000  # mission-level (cluster) bootstrap resamples for the intervals
  bootstrap_seed: 0         # seed of the bootstrap's resampling (deterministic intervals)
  equivalence_missions: 45  # F and Phi_IMM also on missions 12..44 (not recorded) for the equivalence test:
                            # 90% TOST power at a true difference 0 (python -m lfo.evaluation.sizing, docs/results.md)
  equivalence_margin: 0.03  # Phi_IMM ~ F when the paired 95% interval of Phi_IMM - F lies inside +-0.03
