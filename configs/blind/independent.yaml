# Blind diagnosis benchmark: data the diagnosis did not make. Delays of 5-15 ms off
# the 1 ms lattice (alone and paired with friction or saturation), and cases whose true effect
# is outside the vocabulary (slew-rate limit, gear backlash, motor-mount resonance), the
# latter and part of the rest simulated by the second simulator (beamnlp.sim.ivp,
# scipy solve_ivp). Scored per simulator. Generated and scored once, with the frozen diagnosis.
name: independent
seed: 20261216
cases: 44
none: 4
pairs: 5
delay_ms: [5, 15]
delay_alone: 5
delay_friction: 3
delay_saturation: 3
out_of_vocabulary: [slew_rate_limit, backlash, mount_resonance]
ivp_cases: 14
recording_noise: 0.002
duration_s: 8.0
sample_rate_hz: 200.0
three_experiment_fraction: 0.3
