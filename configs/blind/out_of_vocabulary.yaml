# Blind diagnosis benchmark: only true effects outside the diagnosis vocabulary,
# two of each, all simulated by the second simulator (beamnlp.sim.ivp). Right = the result
# says `explained: false`, or names effects that do halve the held-out gap. The mount
# resonance is drawn low and with a light housing (5-9 Hz, coupling 8-15): at the
# `independent` set's 12-25 Hz and 0.15-0.35 it does not show above the recording noise
# (held-out gap 0.011 in its case_39).
name: out_of_vocabulary
seed: 20261217
cases: 6
none: 0
pairs: 0
out_of_vocabulary: [slew_rate_limit, backlash, mount_resonance, slew_rate_limit, backlash, mount_resonance]
ivp_cases: 6
mount_resonance: {freq_hz: [5.0, 9.0], coupling: [8.0, 15.0]}
recording_noise: 0.002
duration_s: 8.0
sample_rate_hz: 200.0
three_experiment_fraction: 0.3
