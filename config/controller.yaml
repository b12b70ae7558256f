# Parameters of the ehb_hil `controller` node, ROS 2 params-file layout (--ros-args --params-file).
# Generated from the schema in ehb_hil/params/schema.py by `python -m ehb_hil.params --write config`;
# test/test_params.py fails when this file and the schema differ: edit the schema, then regenerate.
controller:
  ros__parameters:
    # Controller in the loop: finite-time adaptive (ftac), adaptive baseline or PID; one of 'ftac', 'adaptive', 'pid'
    controller_type: ftac
    # Control loop rate, = plant.sample_rate (Hz); float > 0
    control_rate: 1000.0
    # Finite-time power β of the sig^β terms; float in (0.5, 1)
    beta: 0.67
    # Finite-time adaptive controller (paper Section 3)
    ftac:
      # Linear backstepping gain s1 of step 1 (error z1); float > 0
      s1: 20.0
      # Linear backstepping gain s2 of step 2 (error z2); float > 0
      s2: 15.0
      # Linear backstepping gain s7 of step 3 (error z3); float > 0
      s7: 15.0
      # Linear backstepping gain s12 of step 4 (error z4); float > 0
      s12: 25.0
      # Finite-time gain λ1 of step 1 (error z1); float >= 0
      lambda1: 0.8
      # Finite-time gain λ2 of step 2 (error z2); float >= 0
      lambda2: 0.3
      # Finite-time gain λ7 of step 3 (error z3); float >= 0
      lambda7: 0.2
      # Finite-time gain λ12 of step 4 (error z4); float >= 0
      lambda12: 0.05
      # Width φ of the singularity-free switch replacing sig^β near 0; float > 0
      phi: 0.25
      # Width ε1 of the robust term tanh(z2/ε1) of step 2; float > 0
      eps1: 0.7
      # Width ε2 of the robust term tanh(P2·z3/ε2) of step 3; float > 0
      eps2: 0.2
      # Width ε3 of the robust term tanh(z4/ε3) of step 4; float > 0
      eps3: 1.3
      # Width ε4 of the robust term tanh(P3·z4/ε4) of step 4; float > 0
      eps4: 1.0
      # σ-modification rate pulling the estimates towards the prior (1/s); float >= 0
      leakage_sigma: 0.3
      # Finite-time leakage rate towards the prior (1/s); float >= 0
      leakage_lambda: 0.05
      # Adaptation gains Γ of the 17 estimates
      gamma:
        # Adaptation gain Γ of the estimate tau1; float >= 0
        tau1: 0.0002
        # Adaptation gain Γ of the estimate a2; float >= 0
        a2: 0.05
        # Adaptation gain Γ of the estimate a3; float >= 0
        a3: 0.03
        # Adaptation gain Γ of the estimate D1; float >= 0
        D1: 0.2
        # Adaptation gain Γ of the estimate a1; float >= 0
        a1: 0.0008
        # Adaptation gain Γ of the estimate a21; float >= 0
        a21: 0.02
        # Adaptation gain Γ of the estimate a31; float >= 0
        a31: 0.004
        # Adaptation gain Γ of the estimate D11; float >= 0
        D11: 0.02
        # Adaptation gain Γ of the estimate tau2; float >= 0
        tau2: 2.0e-12
        # Adaptation gain Γ of the estimate b1; float >= 0
        b1: 3.0e-07
        # Adaptation gain Γ of the estimate b2; float >= 0
        b2: 2.0e-08
        # Adaptation gain Γ of the estimate b3; float >= 0
        b3: 4.0e-08
        # Adaptation gain Γ of the estimate D2; float >= 0
        D2: 2.0e-06
        # Adaptation gain Γ of the estimate a11; float >= 0
        a11: 1.0e-13
        # Adaptation gain Γ of the estimate a22; float >= 0
        a22: 2.0e-12
        # Adaptation gain Γ of the estimate a32; float >= 0
        a32: 6.0e-12
        # Adaptation gain Γ of the estimate D12; float >= 0
        D12: 1.0e-11
    # How the ftac/adaptive law adapts: the paper's gradient laws (paper) or RLS identification of the plant from the sensors (identifying, docs/adaptation.md); one of 'paper', 'identifying'
    adaptation: paper
    # RLS plant identifier of the identifying adaptation (docs/adaptation.md)
    identifier:
      # Bandwidth ω of the load regression's filter ω²/(s+ω)² (rad/s); float > 0
      load_bandwidth: 30.0
      # Bandwidth ω of the motor regression's filter ω²/(s+ω)² (rad/s); float > 0
      motor_bandwidth: 10.0
      # Memory of the identifier while the data is informative (s); float > 0
      forgetting_time: 4.0
      # Relative std of the prior of J_m and i·k_d/J_l; float > 0
      inertia_std: 0.2
      # Relative std of the prior of C_m, C_l/J_l and the dead zone; float > 0
      friction_std: 0.1
      # Std of the motor regression's equation error (N·m); float > 0
      torque_noise: 1.0
      # Std of the load regression's equation error (rad/s²); float > 0
      load_accel_noise: 1.0
      # The identifier learns only while the filtered motor speed exceeds this (rad/s); float >= 0
      min_motor_speed: 0.0
      # Each identified value stays within [prior/bound, prior·bound]; float > 1
      bound: 2.0
    # The controller's model of the plant: observer model and adaptive prior
    nominal:
      # Nominal driven-side (load) moment of inertia J_l, the controller's model (kg·m²); float > 0
      J_l: 0.47
      # Nominal drive-side (motor) moment of inertia J_m, the controller's model (kg·m²); float > 0
      J_m: 0.25
      # Nominal driven-side viscous friction coefficient C_l, the controller's model (N·m·s/rad); float > 0
      C_l: 0.14
      # Nominal drive-side viscous friction coefficient C_m, the controller's model (N·m·s/rad); float > 0
      C_m: 0.1
      # Nominal gear-mesh (dead-zone contact) stiffness k_d, the controller's model (N·m/rad); float > 0
      k_d: 0.3
      # Nominal left break point β_l of the backlash dead zone, the controller's model (rad); float > 0
      beta_l: 0.068
      # Nominal right break point β_r of the backlash dead zone, the controller's model (rad); float > 0
      beta_r: 0.056
      # Nominal transmission ratio i, motor rad per load rad, the controller's model; float > 0
      gear_ratio: 20.0
    # Kalman observer of (θl, θl', θm, θm') from the Hall and push-rod readings
    observer:
      # Std of the unmodelled load acceleration in the observer's process noise (rad/s²); float > 0
      load_accel_noise: 3.0
      # Std of the unmodelled motor acceleration in the observer's process noise (rad/s²); float > 0
      motor_accel_noise: 50.0
      # Std of the drift of the estimated motor disturbance, 0 drops that state (rad/s³); float >= 0
      motor_disturbance_drift: 3000.0
      # Control periods by which the push-rod reading lags x1; int in [0, 20]
      push_rod_delay_steps: 1
      # Motor pole pairs the observer assumes for the Hall resolution; int >= 1
      hall_pole_pairs: 4
      # Ball-screw lead the observer assumes (m); float > 0
      push_rod_lead: 0.005
      # Push-rod PWM span the observer assumes (m); float > 0
      push_rod_span: 0.01
      # Push-rod decoder resolution the observer assumes, in bits; int in [1, 32]
      push_rod_bits: 12
      # Push-rod noise std the observer assumes (m); float >= 0
      push_rod_noise_std: 2.0e-06
    # PID baseline on the load angle
    pid:
      # PID proportional gain on the load-angle error (N·m/rad); float >= 0
      kp: 100.0
      # PID integral gain on the load-angle error (N·m/(rad·s)); float >= 0
      ki: 10.0
      # PID derivative gain on the load-angle error (N·m·s/rad); float >= 0
      kd: 2.0
      # Anti-windup bound on the integrated load-angle error (rad·s); float > 0
      integral_limit: 1.0
    # lockstep: the plant owns /clock and waits for each command; realtime: wall clock; one of 'lockstep', 'realtime'
    clock_mode: lockstep
    # A sensor sample older than this makes the controller command zero torque (s); float > 0
    sensor_timeout: 0.005
    # Period of the timing summary on /diagnostics (s); float > 0
    diagnostics_period: 1.0
    # Lockstep: answer the first sample only once a recorder also subscribes to the command and state; bool
    wait_for_recorder: false
