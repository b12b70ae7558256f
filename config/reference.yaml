# Parameters of the ehb_hil `reference` node, ROS 2 params-file layout (--ros-args --params-file).
# Generated from the schema in ehb_hil/params/schema.py by `python -m ehb_hil.params --write config`;
# test/test_params.py fails when this file and the schema differ: edit the schema, then regenerate.
reference:
  ros__parameters:
    # Reference profile of the load angle x_d; one of 'half_sine', 'ramp', 'raised_cosine', 'step'
    profile: half_sine
    # Peak of the half_sine, raised_cosine and step profiles (rad); float
    amplitude: 2.0
    # Period of the half_sine and raised_cosine profiles (s); float > 0
    period: 3.141592653589793
    # Time after the lead-in at which the ramp or step leaves 0 (s); float >= 0
    start: 1.0
    # Ramp rate, nonzero for the ramp profile (rad/s); float
    slope: 5.0
    # Ramp end value, with the sign of slope (rad); float
    final: 1.0
    # Std σ of the Gaussian smoothing window, 0 only for raised_cosine (s); float >= 0
    smoothing_sigma: 0.03
    # Time at rest before the profile starts, >= 6·smoothing_sigma (s); float >= 0
    lead_in: 0.25
    # Profile length after the lead-in (s); float > 0
    duration: 9.42477796076938
    # lockstep: the plant owns /clock and waits for each command; realtime: wall clock; one of 'lockstep', 'realtime'
    clock_mode: lockstep
    # Realtime: rate at which reference samples are published (Hz); float > 0
    publish_rate: 1000.0
    # Wait for a recorder as well as the controller: lockstep, answer /clock only once both subscribe to the reference; realtime, start the profile only then (without it, once the controller subscribes); bool
    wait_for_recorder: false
