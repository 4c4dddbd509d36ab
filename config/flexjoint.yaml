# Parameters of the flexjoint_ros nodes (ros__parameters form).
# Load with: ros2 run flexjoint_ros <node> --ros-args --params-file config/flexjoint.yaml
# The keys /**/plant etc. match the node in any namespace (-r __ns:=/bench1, namespace:=, --namespace).
# Units: seconds, hertz, volts, radians. Read-only parameters are fixed at start;
# the others (marked 'live') can be changed with ros2 param set while running.
/**/plant:
  ros__parameters:
    # simulation and encoder sample rate, Hz
    rate_hz: 1000.0
    # drive simulated time: publish /clock, advance one sample per command (the default: results do not
    # depend on how busy the machine is); false: free-running on the wall clock, for timing studies
    lockstep: true
    # lockstep: simulated seconds per wall-clock second (1: paced for a person watching; 0: as fast as it can)
    real_time_factor: 1.0
    # lockstep: no command for this long (wall clock) -> the controller is reported missing, s (live)
    stall_timeout: 1.0
    # [theta, alpha] joint names in joint_states, in the order published
    joint_names: ["servo", "arm"]
    # joint_states and motor_voltage QoS: 'reliable' (lockstep needs it; a recorder gets every message)
    # or 'best_effort' (a lost packet is dropped, not retransmitted late: for lossy networks)
    qos_reliability: "reliable"
    # free-running: start stepping once a controller publishes motor_voltage (lockstep always waits)
    wait_for_controller: true
    # start once joint_states and motor_voltage each have this many subscribers (2 with a recorder)
    wait_for_subscribers: 1
    # also hold until a message on plant/start (std_msgs/Empty); flexjoint run sends it
    wait_for_start: false
    # publish the true state and the applied voltage on plant/state (ground truth), state_batch samples per message
    publish_true_state: true
    # samples per plant/state message (rows of its layout)
    state_batch: 20
    # also publish encoder-free true velocities (the real encoders give none)
    publish_velocities: false
    # amplifier limit, V (commands beyond it are saturated and counted) (live)
    voltage_limit: 10.0
    # encoder resolution, counts per revolution (4096, or 8192 high-res)
    counts_per_rev: 4096
    # watchdog: no command for this long -> 0 V and one warning, s (live)
    command_timeout: 0.05
    # matched input disturbance amplitude, V (the paper: 2)
    disturbance_amplitude: 2.0
    # disturbance frequency, Hz (the paper: 1 rad/s)
    disturbance_frequency_hz: 0.159154943092
    # true plant's phase-variable last row and b4 scaled by 1 + this (paper: 0.4)
    uncertainty: 0.4
    # true joint stiffness Ks / nominal
    stiffness_scale: 1.0
    # true arm inertia Jarm / nominal
    arm_inertia_scale: 1.0
    # true viscous damping Beq / nominal
    damping_scale: 1.0
    # the link's own viscous damping B_arm between hub and arm, N*m*s/rad (0: none, as the paper and Quanser's
    # config_rotflex.m; the controller's model has none); the arm's damping ratio is B_arm / (2 sqrt(Ks Jarm))
    link_damping: 0.0
    # [theta, alpha, theta_dot, alpha_dot] at start, rad and rad/s
    initial_state: [0.0, 0.0, 0.0, 0.0]
    # stop stepping after this much simulated time, s (0: run until stopped)
    duration: 0.0
    # more than one publisher on motor_voltage: report it and hold 0 V until one is left (false: only report) (live)
    exclusive_command: true
    # rclpy executor: 'events' (EventsExecutor, about a third of the CPU per message) or 'single_threaded'
    executor: "events"
    # SCHED_FIFO priority of the loop thread, 1-99 (0: normal scheduling; needs CAP_SYS_NICE or an rtprio limit)
    realtime_priority: 0
/**/controller:
  ros__parameters:
    # control rate, Hz; the sample time Ts = 1/rate_hz
    rate_hz: 1000.0
    # [theta, alpha] joint names, found by name in joint_states (any order; other joints ignored)
    joint_names: ["servo", "arm"]
    # sliding-surface pole, 1/s (> 0; safe: <= 0.1/Ts, 100 at 1 kHz) (live)
    k: 5.0
    # UDE filter time constant, s (safe: >= 5 Ts, 5 ms at 1 kHz; the discrete UDE diverges from Ts/2) (live)
    tau: 0.01
    # 'measurement': one control step per new joint_states (lowest latency); 'timer': a timer at rate_hz -- lockstep:
    # on simulated time (/clock), each step on the sample of its instant (the same results); free-running: on the wall clock
    trigger: "measurement"
    # the closed loop the law makes the plant follow: 'unit_dc' (y_m settles at u_m, a tip-angle set-point, in
    # about 2.3 s), 'paper' (eq. 39, which integrates u_m: the paper's ramp), 'courseware' (unit DC, the state
    # feedback's default poles 20, 0.6, 30, 40) or 'poles' (unit DC, reference_poles); changed bumplessly while
    # running (live)
    # The default is a set-point demo: the tip swings between +20 and -20 deg every 2.5 s.
    # The paper's ramp: reference_model "paper", command_shape "step", command_amplitude 1.0.
    reference_model: "unit_dc"
    # reference_model 'poles': [wn rad/s, zeta, p3 rad/s, p4 rad/s], the pair -zeta wn +/- j wn sqrt(1 - zeta^2)
    # (zeta in (0, 1]) and -p3, -p4, as feedback_poles; a unit-DC model that the sampled loop can follow (live)
    reference_poles: [20.0, 0.6, 30.0, 40.0]
    # u_m(t): 'step', 'square', 'sine' or 'ramp' (amplitude per second) (live)
    command_shape: "square"
    # u_m amplitude (rad with unit_dc: 0.35 = 20 deg) (live)
    command_amplitude: 0.35
    # u_m period for square and sine, s (live)
    command_period: 5.0
    # 'filter': filtered derivative of the encoder positions; 'message': the velocities in joint_states (plant with
    # publish_velocities); 'observer': a Kalman observer on the nominal model with an input-disturbance state, driven
    # by the voltage sent, predicting each sample to when its command lands (free-running: from its stamp's age)
    velocity_source: "filter"
    # free-running: the servo's effort in joint_states is the voltage the plant applied (the package's plant and
    # hardware nodes say it): until it reports one other than 0 V after a start or a re-initialisation, none of the
    # commands has reached the motor, and the law starts afresh at each sample; false for a plant whose effort means
    # something else
    applied_from_effort: true
    # free-running, velocity_source 'filter': samples whose typical age (the median of the last 64) is past this
    # detune the law, tau doubled per doubling of the age (at most 8 times) and k doubled, until it has been below 0.7
    # of it for 1 s: a round trip of 2 x 2 ms ran the paper's gains away; so does more than half of the samples never
    # coming (a plant standing still); 0: never, s
    detune_age: 0.001
    # velocity_source 'observer': the input disturbance's random-walk intensity, V/sqrt(s) (larger: a faster, noisier
    # estimate)
    observer_disturbance_rate: 10.0
    # [servo, arm] cut-offs of the filtered derivative, Hz (Quanser's own 50/25 make this loop limit-cycle)
    filter_cutoffs_hz: [100.0, 100.0]
    # damping ratio of the filtered derivative
    filter_damping: 0.9
    # no good joint_states for this long -> 0 V and a warning, s (live)
    measurement_timeout: 0.05
    # joint_states and motor_voltage QoS: 'reliable' or 'best_effort' (the plant's setting, for lossy networks)
    qos_reliability: "reliable"
    # run on the plant's simulated time, one step per measurement
    lockstep: true
    # amplifier limit, V: the command is clipped to +/- this (the plant's voltage_limit) (live)
    voltage_limit: 10.0
    # the law: 'ude_smc' (the paper's), 'smc' (without the UDE) or 'state_feedback' (the Quanser courseware's) (live)
    law: "ude_smc"
    # law state_feedback: its gain by 'poles' or 'lqr', on the nominal model (live)
    feedback_design: "poles"
    # design poles [wn rad/s, zeta, p3 rad/s, p4 rad/s]: -zeta wn +/- j wn sqrt(1-zeta^2), -p3, -p4 (the courseware's) (live)
    feedback_poles: [20.0, 0.6, 30.0, 40.0]
    # design lqr: the diagonal of Q on [theta, alpha, theta_dot, alpha_dot], and R (an example weighting) (live)
    lqr_q: [200.0, 300.0, 0.0, 0.0]
    lqr_r: 1.0
    # while clipped: 'back_calculation' (no wind-up), 'integral', 'conditional' or 'none' (see the README)
    anti_windup: "back_calculation"
    # control steps per controller/internals message (rows of its layout)
    internals_batch: 20
    # more than one publisher on joint_states: report it and hold 0 V until one is left (false: only report) (live)
    exclusive_command: true
    # rclpy executor: 'events' or 'single_threaded'
    executor: "events"
    # SCHED_FIFO priority of the loop thread, 1-99 (0: normal scheduling)
    realtime_priority: 0
/**/recorder:
  ros__parameters:
    # bag directory to create (empty: flexjoint_YYYYmmdd_HHMMSS in the working directory)
    output: ""
    # topics to record: the loop's own joint_states and motor_voltage in their standard types (every
    # message: Foxglove, PlotJuggler and ros2 bag read them), the batched controller/internals and
    # plant/state (every sample of the controller and of the true plant), /diagnostics
    topics: ["joint_states", "motor_voltage", "controller/internals", "plant/state", "/diagnostics", "reference", "/parameter_events"]
    # recorded when somebody publishes them; their absence is not a warning
    optional_topics: ["reference", "/parameter_events"]
    # MCAP chunk size, bytes (at most 1 MiB, rosbags' own): a chunk is flushed to disk, and survives a kill, once full or flush_period old
    chunk_size: 1048576
    # close and flush the open chunk at least this often, s
    flush_period: 0.25
    # MCAP chunk compression: 'none' or 'zstd'
    compression: "none"
/**/live:
  ros__parameters:
    # address the Foxglove WebSocket server listens on (127.0.0.1: this machine only)
    host: "127.0.0.1"
    # its port (0: any free port, said in the log and on /diagnostics)
    port: 8765
    # samples per second streamed of the 1 kHz loop (a browser plots this)
    rate_hz: 50.0
    # messages queued per client; a slow or vanished client loses the oldest, never slows the node
    backlog: 1024

# The real rig through a Quanser HIL board (ros2 run flexjoint_ros hardware; flexjoint run --hardware CARD;
# docs/how-to/hardware.md). Confirm the three signs on a new bench with flexjoint rig-check before closing a loop.
/**/hardware:
  ros__parameters:
    # the data-acquisition board: a Quanser card type for quanser.hardware (q2_usb, q8_usb, qpid_e, qube_servo2_usb,
    # qube_servo3_usb) or 'fake' (the package's stand-in board, with the exact plant behind it)
    card_type: "q2_usb"
    # the board's identifier, as Quanser's HIL.open takes it ('0' for the first board)
    card_id: "0"
    # card_type 'fake': the amplitude of the stand-in rig's input disturbance, V (the shipped plant's 2 sin t; 0: a
    # quiet rig); it acts from the sample clock's start
    fake_disturbance: 2.0
    # [theta, alpha] joint names in joint_states (the plant publishes them in this order; the controller finds them by
    # name in any order, ignoring other joints), e.g. a ros2_control joint_state_broadcaster's names
    joint_names: ["servo", "arm"]
    # encoder channels [servo theta, link alpha] (Quanser's q_srv02_rotflex: 0, 1)
    encoder_channels: [0, 1]
    # analog output channel to the amplifier (q_srv02_rotflex: 0)
    analog_channel: 0
    # encoder counts per revolution [theta, alpha] in quadrature (4096; 8192 for the high-resolution option)
    counts_per_rev: [4096, 4096]
    # +1 or -1: the servo angle is theta_sign x its encoder's counts (confirm on the bench: flexjoint rig-check)
    theta_sign: 1
    # +1 or -1: the link angle is alpha_sign x its encoder's counts (q_srv02_rotflex: -1, 'Rotflex Dir Adj')
    alpha_sign: -1
    # +1 or -1: the DAC gets voltage_sign x the command (q_srv02_rotflex: -1, 'Direction Convention'; a positive DAC
    # voltage turns the servo's encoder negative)
    voltage_sign: -1
    # amplifier command limit, V: beyond it clipped and counted (live)
    voltage_limit: 10.0
    # |theta| past this, rad (the courseware's 90 deg): 0 V latched until ~/clear_fault or a restart
    theta_limit: 1.5707963267948966
    # |alpha| past this, rad (the courseware's 90 deg): 0 V latched until ~/clear_fault or a restart
    alpha_limit: 1.5707963267948966
    # no command for this long -> 0 V (checked at every sample), s (live)
    command_timeout: 0.05
    # the board's own watchdog, s: not reloaded for this long (the loop stopped), the board sets 0 V by itself and
    # refuses I/O; the node then stops
    watchdog_timeout: 0.1
    # the board's sample clock (HARDWARE_CLOCK_0), Hz
    rate_hz: 1000.0
    # stop after this long, s (0: run until stopped)
    duration: 0.0
    # start the board's sample clock (and its watchdog) only at a message on plant/start (flexjoint run sends it once
    # the recorder reads every topic); meanwhile 0 V
    wait_for_start: false
    # publish plant/state: the encoders' angles, their differences, the voltage
    publish_true_state: true
    # plant/state samples per message
    state_batch: 20
    # joint_states and motor_voltage QoS: 'reliable' (lockstep needs it; a recorder gets every message) or
    # 'best_effort' (a lost packet is dropped, not retransmitted late: for lossy networks)
    qos_reliability: "reliable"
    # with more than one publisher on the loop topic this node reads (the plant: motor_voltage, the controller:
    # joint_states), report it and hold 0 V until one is left; false: only report it (live)
    exclusive_command: true
    # rclpy executor: 'events' (rclpy.experimental.EventsExecutor, about a third of the CPU per message) or
    # 'single_threaded' (SingleThreadedExecutor, to compare)
    executor: "events"
    # SCHED_FIFO priority of the loop thread, 1-99 (0: normal scheduling); needs CAP_SYS_NICE or an rtprio limit, else
    # one warning and normal scheduling
    realtime_priority: 0
