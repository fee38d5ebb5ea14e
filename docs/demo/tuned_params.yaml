# tuned_params.yaml: /work/main/install/servo_axis_sim/share/servo_axis_sim/config/table.yaml with the final gains of the IPSO run in docs/demo (online).
# The default simulated X-Y table (ROS 2 parameters file): a lab-scale high-speed, high-precision
# X-Y worktable like the paper's (Huang et al. 2016, Fig. 2): light tables on 20 mm ball screws,
# 750 W-class servo motors. The heavy machine-tool variant is config/table_heavy.yaml.
# Nodes: --ros-args --params-file config/table.yaml; offline: servo_axis_sim.table_config.
# The keys (/**/x/axis_sim, ...) apply in any namespace: one file for every table of a shop.
# Every value: unit, and where it comes from. The model and the sources: docs/plant.md.
# "EA2001" = Erkorkmaz & Altintas, IJMTM 41 (2001) 1487-1509 (feed-drive model structure and
# identification); "cat." = typical catalogue value for a 750 W low-inertia servo motor (rated
# 2.4 N*m at 3000 rpm) and a 20 mm x 10 mm-lead ball screw; "calib." = chosen so that the
# calibration targets hold (docs/plant.md §1, test/test_calibration.py).

/**/x/axis_sim:
  ros__parameters:
    axis: 'x'
    # Feedback gains: the paper's "before" values (Huang et al. 2016, Table 2).
    kpp: 500.0                  # [1/s] paper Table 2, before
    kvp: 0.05997409669468534                   # [V*s/mm] paper Table 2, before
    kvi: 1.0                    # [V/mm] paper Table 2, before
    feedforward_mode: paper     # eq. 4: kvf = 1, kaf = J/(rg*Kt) from this nominal plant
    kvf: 1.0                    # [-] used only in manual mode
    kaf: 0.0                    # [V*s^2/mm] used only in manual mode
    motor_inertia: 1.2e-4       # [kg*m^2] cat.: rotor of a 750 W low-inertia motor (~1.0e-4) + coupling
    screw_inertia: 7.4e-5       # [kg*m^2] solid steel screw d = 20 mm, length 0.6 m: pi*rho*L*d^4/32
    table_mass: 30.0            # [kg] X table + fixture + workpiece of a lab worktable (assumed)
    screw_lead: 10.0            # [mm] cat.: 10 mm lead ball screw (rg = 1.59 mm/rad)
    compliant_screw: true       # two-mass motor/screw - table model (EA2001 structure + axial mode)
    axial_stiffness: 50.0       # [N/um] cat.: screw (root d 17 mm, 0.6 m, ~80) + nut (~300) + support bearing (~400) in series
    axial_damping_ratio: 0.03   # [-] typical structural damping of the first axial mode (2-5 %)
    motor_viscous_friction: 1.0e-3   # [N*m*s/rad] order of EA2001's identified viscous friction, smaller motor
    motor_coulomb_friction: 0.12     # [N*m] motor seal, support bearings, nut preload of a 20 mm screw
    table_viscous_friction: 100.0    # [N*s/m] rolling guideways with lubricant (assumed)
    table_coulomb_friction: 25.0     # [N] rolling guides mu ~ 0.01 on 30 kg + wiper seals and covers ~20 N
    stribeck_ratio: 1.3         # [-] static/Coulomb friction (assumed, mild Stribeck)
    stribeck_velocity: 0.5      # [mm/s] table speed of the Stribeck decay (assumed)
    friction_smoothing_velocity: 0.02   # [mm/s] numerical smoothing of sign(v) (model choice)
    torque_constant: 5.0        # [N*m/V] drive torque per unit of the paper's "volt" (calib., docs/plant.md §1)
    torque_limit: 7.2           # [N*m] cat.: 3x rated torque (peak) of a 750 W motor
    torque_filter_time_constant: 3.0e-5   # [s] drive's torque-command low-pass (30 us, corner 5.3 kHz): chosen within the drives' range, docs/plant.md §3
    current_loop_bandwidth: 2000.0   # [Hz] cat.: current-loop bandwidth of a current 750 W servo drive (2-3 kHz)
    computation_delay: true     # drive output applied one 125 us loop cycle after its measurement
    loop_rate_multiple: 8       # [-] drive loops at 8 kHz, 8x the 1 kHz command rate
    position_feedback: motor_encoder  # semi-closed loop (rotary encoder), as usual on ball-screw tables
    motor_encoder_counts: 1048576     # [1/rev] cat.: 20-bit encoder (9.5 nm at 10 mm lead)
    scale_resolution: 5.0e-5    # [mm] cat.: 50 nm linear scale (the table-side reading; feedback with linear_scale)
    measurement_noise: 0.0      # [mm] none by default (quantization only)
    transport_delay: false      # one 1 ms fieldbus cycle CNC -> drive; off: see docs/plant.md §4
    max_following_error: 1.0    # [mm] following-error monitor (typical drive default)
    max_velocity: 1000.0        # [mm/s] runaway monitor (2x a 30 m/min rapid)
    max_saturation_time: 0.2    # [s] monitor for a drive held at its torque limit
    max_rms_torque: 4.8         # [N*m] I2t overload monitor: 2x the rated 2.4 N*m of a 750 W motor (cat.)
    overload_time_constant: 1.0 # [s] I2t filter time constant: 3x rated trips in 0.6 s (cat. order)
    seed: 1                     # [-] noise generator seed

/**/y/axis_sim:
  ros__parameters:
    axis: 'y'
    kpp: 500.0                  # [1/s] paper Table 2, before
    kvp: 0.06                   # [V*s/mm] paper Table 2, before
    kvi: 1.0                   # [V/mm] paper Table 2, before
    feedforward_mode: paper     # eq. 4 from this nominal plant
    kvf: 1.0                    # [-] used only in manual mode
    kaf: 0.0                    # [V*s^2/mm] used only in manual mode
    motor_inertia: 1.2e-4       # [kg*m^2] cat.: same 750 W motor as X
    screw_inertia: 8.6e-5       # [kg*m^2] steel screw d = 20 mm, length 0.7 m
    table_mass: 60.0            # [kg] Y saddle + the whole X axis it carries (assumed)
    screw_lead: 10.0            # [mm] cat.: 10 mm lead
    compliant_screw: true       # two-mass model
    axial_stiffness: 45.0       # [N/um] as X with a 0.7 m screw (~68 N/um, 1/L)
    axial_damping_ratio: 0.03   # [-] as X
    motor_viscous_friction: 1.0e-3   # [N*m*s/rad] as X
    motor_coulomb_friction: 0.12     # [N*m] as X
    table_viscous_friction: 150.0    # [N*s/m] longer, more loaded guideways (assumed)
    table_coulomb_friction: 40.0     # [N] rolling guides mu ~ 0.01 on 60 kg + seals and covers ~35 N
    stribeck_ratio: 1.3         # [-] as X
    stribeck_velocity: 0.5      # [mm/s] as X
    friction_smoothing_velocity: 0.02   # [mm/s] as X
    torque_constant: 5.0        # [N*m/V] same drive scaling as X
    torque_limit: 7.2           # [N*m] same motor as X
    torque_filter_time_constant: 3.0e-5   # [s] as X
    current_loop_bandwidth: 2000.0   # [Hz] as X
    computation_delay: true     # as X
    loop_rate_multiple: 8       # [-] as X
    position_feedback: motor_encoder  # as X
    motor_encoder_counts: 1048576     # [1/rev] as X
    scale_resolution: 5.0e-5    # [mm] as X
    measurement_noise: 0.0      # [mm] as X
    transport_delay: false      # as X
    max_following_error: 1.0    # [mm] as X
    max_velocity: 1000.0        # [mm/s] as X
    max_saturation_time: 0.2    # [s] as X
    max_rms_torque: 4.8         # [N*m] as X (same motor)
    overload_time_constant: 1.0 # [s] as X
    seed: 2                     # [-] noise generator seed

/**/trajectory:
  ros__parameters:
    radius: 10.0                # [mm] paper: tuning circle R = 10 mm
    center_x: 0.0               # [mm]
    center_y: 0.0               # [mm]
    feed: 600.0                 # [mm/min] paper: 600 mm/min
    direction: ccw              # counter-clockwise
    sample_period: 0.001        # [s] paper Table 1: Ts = 1 ms
    lead_in_time: 0.5           # [s] jerk-limited ramp from rest
