# The seeds' worst-case scenario with every addition beyond the seeds switched on (README, "beyond the seeds").
# Worst-case WFIRST/Roman geometry: the parameter table of "Precise and Efficient Formation Keeping at
# Earth-Sun L2 for Starshade Missions" (our readings of it: docs/design.md, section 7).
# improved.yaml: worst_case.yaml (the seeds' system) with every addition beyond the seeds switched on
# (README "Beyond the seeds"). Everything else is identical to worst_case.yaml.
# ROS 2 params file: every section is a node name; `/**` applies to every node that declares the key;
# `dispersions` holds the per-run Monte Carlo 3-sigma values (read by the orchestrator only).
# Values not listed take the documented defaults of each node (python scripts/run_formation.py --help,
# README "Parameters").

/**:
  ros__parameters:
    command_delay_s: 1.0          # known command-to-thrust delay (s)
    mass:
      dry_kg: 1200.0              # starshade dry mass, known (kg)
      propellant_kg: 100.0        # propellant known on board (kg)
    thrusters:
      force_n: 22.0               # flight-qualified bipropellant 22 N thrusters
      isp_s: 230.0                # specific impulse (s), typical of 22 N biprop
      # 16 thrusters: 8 azimuths on the 5 m hub rim x (+z, -z) pairs, each canted 45 deg to the
      # spin axis; body frame, metres, from the centre of mass. Thruster 2j thrusts toward +z.
      positions: [
       5.0000000000,  0.0000000000,  0.1000000000,
       5.0000000000,  0.0000000000, -0.1000000000,
       3.5355339059,  3.5355339059,  0.1000000000,
       3.5355339059,  3.5355339059, -0.1000000000,
       0.0000000000,  5.0000000000,  0.1000000000,
       0.0000000000,  5.0000000000, -0.1000000000,
      -3.5355339059,  3.5355339059,  0.1000000000,
      -3.5355339059,  3.5355339059, -0.1000000000,
      -5.0000000000,  0.0000000000,  0.1000000000,
      -5.0000000000,  0.0000000000, -0.1000000000,
      -3.5355339059, -3.5355339059,  0.1000000000,
      -3.5355339059, -3.5355339059, -0.1000000000,
      -0.0000000000, -5.0000000000,  0.1000000000,
      -0.0000000000, -5.0000000000, -0.1000000000,
       3.5355339059, -3.5355339059,  0.1000000000,
       3.5355339059, -3.5355339059, -0.1000000000
      ]
      directions: [
      -0.7071067812,  0.0000000000,  0.7071067812,
      -0.7071067812,  0.0000000000, -0.7071067812,
      -0.5000000000, -0.5000000000,  0.7071067812,
      -0.5000000000, -0.5000000000, -0.7071067812,
      -0.0000000000, -0.7071067812,  0.7071067812,
      -0.0000000000, -0.7071067812, -0.7071067812,
       0.5000000000, -0.5000000000,  0.7071067812,
       0.5000000000, -0.5000000000, -0.7071067812,
       0.7071067812, -0.0000000000,  0.7071067812,
       0.7071067812, -0.0000000000, -0.7071067812,
       0.5000000000,  0.5000000000,  0.7071067812,
       0.5000000000,  0.5000000000, -0.7071067812,
       0.0000000000,  0.7071067812,  0.7071067812,
       0.0000000000,  0.7071067812, -0.7071067812,
      -0.5000000000,  0.5000000000,  0.7071067812,
      -0.5000000000,  0.5000000000, -0.7071067812
      ]

starshade_env:
  ros__parameters:
    epoch_tdb_jd: 2461406.5       # sim time 0 (TDB Julian date)
    formation:
      distance_m: 38.8e+6         # telescope-starshade distance (seeds: 38.8 Mm)
      earth_angle_deg: 43.5       # Earth-telescope-starshade angle (seeds)
      los_azimuth_mode: worst_case  # LOS azimuth about telescope->Earth chosen for max lateral disturbance
    attitude:
      spin_rate_deg_s: 2.0
      axis_offset_deg: 1.0
      precession_rate_deg_s: 4.0
    thrusters:
      min_on_time_s: 0.005        # true minimum on-time: shorter pulses do not fire
      delay_s: 1.0
      delay_3sigma_s: 0.05
      magnitude_variation_3sigma: 0.01
      angle_variation_3sigma_deg: 0.1

shear_sensor:
  ros__parameters:
    sensor_model: conservative    # blue band 8th mag curve scaled to 0.30 m best 3-sigma; 'image' = full LOWFS chain
    conservative:
      sigma_reported_at: measured # the reported sigma is the curve at the measured offset (what the FSW can know)
    sample_period_s: 1.0
    systematic_delay_s: 1.0

range_sensor:
  ros__parameters:
    sigma_3_m: 500.0              # S-band ranging, 3-sigma
    sample_period_s: 1.0
    systematic_delay_s: 1.0

attitude_sensor:
  ros__parameters:
    attitude_sigma_3_arcsec: 20.0
    rate_sigma_3_deg_s: 0.01

estimator:
  ros__parameters:
    estimate_delta_v_scale: true  # addition: hidden 10th state, the realised/commanded dv scale
    sensor_delay_compensation:
      enabled: true               # addition: subtract a calibrated 1 s from every shear/range tag
    burn:
      attitude_hold_3sigma_deg: 0.0  # no turn to cover: the allocator predicts the attitude

deadband_controller:
  ros__parameters:
    calibration:
      enabled: true               # addition: learn the dv scale from the velocity after each burn
    control_radius_m: 1.0
    inner_threshold_m: 0.7
    outer_threshold_m: 0.9
    targeting_radius_m: 0.7
    rate_deadzone_mps: 0.1
    longitudinal_cap_fraction: 0.5

thrust_allocator:
  ros__parameters:
    predict_attitude: true        # addition: predict the spin through the delay and the burn (QPCAP holds the attitude)
    min_on_time_s: 0.00525        # minimum on-time assumed on board
    quantization_s: 0.0005

dispersions:
  ros__parameters:
    enabled: true
    initial_lateral_position_3sigma_m: 0.7
    initial_lateral_velocity_3sigma_mps: 0.0075
    initial_longitudinal_position_3sigma_m: 150.0e+3
    initial_longitudinal_velocity_3sigma_mps: 0.2
    propellant_mass_3sigma_kg: 50.0
    thrust_magnitude_bias_known_3sigma: 0.01
    thrust_magnitude_bias_unknown_3sigma: 0.02
    thrust_angle_bias_known_3sigma_deg: 1.0
    thrust_angle_bias_unknown_3sigma_deg: 0.75
    sensor_clock_period_3sigma_s: 0.010
    sensor_time_tag_3sigma_s: 0.100
    estimate_lateral_position_3sigma_m: 0.3
    estimate_longitudinal_position_3sigma_m: 500.0
    estimate_lateral_velocity_3sigma_mps: 0.0003
    estimate_longitudinal_velocity_3sigma_mps: 0.2
    estimate_acceleration_3sigma_mps2: 3.0e-6
    attitude_phases_uniform: true # spin and precession phases uniform on [0, 360) deg per run
