# The heavy simulated X-Y table (ROS 2 parameters file): a machine-tool axis of 150 / 300 kg
# moving mass on 32 mm screws with 1 kW motors. Not the default (that is config/table.yaml, a
# lab-scale worktable like the paper's): under the paper's very high gains (Kpp 460 1/s) this
# axis needs a 100 N*m/V drive scaling and a velocity loop above its 126-175 Hz axial modes, so
# it is stiffness-limited, follows within a fraction of a micrometre and sits on a stability
# cliff (docs/plant.md §6). Kept as an option: `--params-file config/table_heavy.yaml`.
# "EA2001" = Erkorkmaz & Altintas, IJMTM 41 (2001) 1487-1509 (feed-drive model structure and
# identification); "cat." = typical catalogue value for a 1 kW servo motor and a
# 32 mm x 10 mm-lead ball screw; "calib." = chosen for the paper's gain box (docs/plant.md).

/**/x/axis_sim:
  ros__parameters:
    axis: 'x'
    # Feedback gains: the paper's "before" values (Huang et al. 2016, Table 2).
    kpp: 460.0                  # [1/s] paper Table 2, before
    kvp: 0.03                   # [V*s/mm] paper Table 2, before
    kvi: 0.6                    # [V/mm] paper Table 2, before
    feedforward_mode: paper     # eq. 4: kvf = 1, kaf = J/(rg*Kt) from this nominal plant
    kvf: 1.0                    # [-] used only in manual mode
    kaf: 0.0                    # [V*s^2/mm] used only in manual mode
    motor_inertia: 1.0e-3       # [kg*m^2] cat.: rotor of a ~1 kW medium-inertia motor + coupling
    screw_inertia: 8.1e-4       # [kg*m^2] solid steel screw d = 32 mm, length 1.0 m: pi*rho*L*d^4/32
    table_mass: 150.0           # [kg] table + workpiece fixture (assumed)
    screw_lead: 10.0            # [mm] cat.: 10 mm lead ball screw (rg = 1.59 mm/rad)
    compliant_screw: true       # two-mass motor/screw - table model (EA2001 structure + axial mode)
    axial_stiffness: 150.0      # [N/um] cat.: screw (fixed-supported, 1 m, ~250) + nut and thrust bearing (~375) in series
    axial_damping_ratio: 0.03   # [-] typical structural damping of the first axial mode (2-5 %)
    motor_viscous_friction: 2.0e-3   # [N*m*s/rad] order of EA2001's identified viscous friction
    motor_coulomb_friction: 0.15     # [N*m] motor seals, support bearings, nut preload (EA2001 order)
    table_viscous_friction: 200.0    # [N*s/m] rolling guideways with lubricant (assumed)
    table_coulomb_friction: 35.0     # [N] rolling guides mu ~ 0.01 on 150 kg + wiper seals ~20 N
    stribeck_ratio: 1.3         # [-] static/Coulomb friction (assumed, mild Stribeck)
    stribeck_velocity: 0.5      # [mm/s] table speed of the Stribeck decay (assumed)
    friction_smoothing_velocity: 0.02   # [mm/s] numerical smoothing of sign(v) (model choice)
    torque_constant: 100.0      # [N*m/V] drive torque per unit of the paper's "volt" (calib., docs/plant.md)
    torque_limit: 10.0          # [N*m] cat.: ~3x rated torque (peak) of a 1 kW motor
    torque_filter_time_constant: 3.0e-5   # [s] drive's torque-command low-pass, as the lab table's (docs/plant.md §3)
    current_loop_bandwidth: 1000.0   # [Hz] cat.: current-loop bandwidth of an industrial servo drive
    computation_delay: true     # drive output applied one 125 us loop cycle after its measurement
    loop_rate_multiple: 8       # [-] drive loops at 8 kHz, 8x the 1 kHz command rate
    position_feedback: motor_encoder  # semi-closed loop (rotary encoder), as usual on ball-screw tables
    motor_encoder_counts: 1048576     # [1/rev] cat.: 20-bit encoder (9.5 nm at 10 mm lead)
    scale_resolution: 5.0e-5    # [mm] cat.: 50 nm linear scale (used with position_feedback: linear_scale)
    measurement_noise: 0.0      # [mm] none by default (quantization only)
    transport_delay: false      # one 1 ms fieldbus cycle CNC -> drive; off: see docs/plant.md §4
    max_following_error: 1.0    # [mm] following-error monitor (typical drive default)
    max_velocity: 1000.0        # [mm/s] runaway monitor (2x a 30 m/min rapid)
    max_saturation_time: 0.2    # [s] monitor for a drive held at its torque limit
    max_rms_torque: 6.4         # [N*m] I2t overload monitor: 2x the rated 3.2 N*m of a 1 kW motor (cat.)
    overload_time_constant: 1.0 # [s] I2t filter time constant: 3x rated trips in 0.6 s (cat. order)
    seed: 1                     # [-] noise generator seed

/**/y/axis_sim:
  ros__parameters:
    axis: 'y'
    kpp: 460.0                  # [1/s] paper Table 2, before
    kvp: 0.04                   # [V*s/mm] paper Table 2, before
    kvi: 0.56                   # [V/mm] paper Table 2, before
    feedforward_mode: paper     # eq. 4 from this nominal plant
    kvf: 1.0                    # [-] used only in manual mode
    kaf: 0.0                    # [V*s^2/mm] used only in manual mode
    motor_inertia: 1.0e-3       # [kg*m^2] cat.: same 1 kW motor as X
    screw_inertia: 9.7e-4       # [kg*m^2] steel screw d = 32 mm, length 1.2 m
    table_mass: 300.0           # [kg] Y saddle + the whole X axis it carries (assumed)
    screw_lead: 10.0            # [mm] cat.: 10 mm lead
    compliant_screw: true       # two-mass model
    axial_stiffness: 135.0      # [N/um] X's nut + bearing (~375 N/um) with a 1.2 m screw (~210 N/um, 1/L)
    axial_damping_ratio: 0.03   # [-] as X
    motor_viscous_friction: 2.0e-3   # [N*m*s/rad] as X
    motor_coulomb_friction: 0.15     # [N*m] as X
    table_viscous_friction: 300.0    # [N*s/m] longer, more loaded guideways (assumed)
    table_coulomb_friction: 60.0     # [N] rolling guides mu ~ 0.01 on 300 kg + seals ~30 N
    stribeck_ratio: 1.3         # [-] as X
    stribeck_velocity: 0.5      # [mm/s] as X
    friction_smoothing_velocity: 0.02   # [mm/s] as X
    torque_constant: 100.0      # [N*m/V] same drive scaling as X
    torque_limit: 10.0          # [N*m] same motor as X
    torque_filter_time_constant: 3.0e-5   # [s] as X
    current_loop_bandwidth: 1000.0   # [Hz] as X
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
    max_rms_torque: 6.4         # [N*m] as X (same motor)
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
