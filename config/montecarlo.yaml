# flexjoint montecarlo: the rig's uncertain parameters, drawn per run (seeded).
#
# Each run is the shipped set-point demo (config/flexjoint.yaml's loop: the
# UDE sliding-mode law, k = 5 1/s, tau = 10 ms, the unit-DC reference, a
# +/-0.35 rad square of 5 s, encoders, velocity filter, +/-10 V) on a rig whose
# parameters differ from the controller's nominal model as drawn below.
#
# A parameter is {dist: uniform, rel: f} (nominal * (1 +/- f)), {dist: uniform,
# abs: a} (nominal +/- a), {dist: normal, rel: f | abs: a} (standard deviation
# f * nominal or a, clipped at 3 sd) or, for delay_steps, {dist: integers, low,
# high}. "nominal:" moves a distribution's centre (the controller keeps the
# nominal model). Parameters: any QuanserParams field (Ks, Jarm, Jeq, Beq, Rm,
# Kt, Km, Kg, eta_m, eta_g), amplifier_gain, disturbance_amplitude (V),
# disturbance_frequency_hz, encoder_offset_theta, encoder_offset_alpha (rad),
# delay_steps (samples), uncertainty (the paper's, on the phase-variable row).
runs: 1000
seed: 1
parameters:
  Ks: {dist: uniform, rel: 0.2}                    # joint stiffness: springs vary by batch
  Jarm: {dist: normal, rel: 0.1}                   # arm inertia (load attached or not)
  Jeq: {dist: uniform, rel: 0.1}
  Beq: {dist: uniform, rel: 0.5}                   # viscous friction: poorly known
  Rm: {dist: uniform, rel: 0.1}                    # armature resistance warms up
  amplifier_gain: {dist: uniform, rel: 0.05}       # VoltPAQ gain error
  disturbance_amplitude: {dist: uniform, abs: 1.0}  # 1..3 V
  disturbance_frequency_hz: {dist: uniform, rel: 0.5}
  encoder_offset_theta: {dist: uniform, abs: 0.0031}  # +/- 2 counts of 4096
  encoder_offset_alpha: {dist: uniform, abs: 0.0008}  # +/- 0.5 count: the arm homed at rest
  delay_steps: {dist: integers, low: 0, high: 1}   # the command at this sample or the next
loop:
  duration: 10.0
  stable_tolerance: 0.5    # rad: max |e| over the last second of a stable run (a diverging or limit-cycling one is far past it)
