# Blind diagnosis benchmark: held-out EVALUATION set. Never tune on it: run it once the
# diagnosis is frozen, and commit the scorer's output as it comes.
name: eval
seed: 20261214
cases: 32
none: 5
pairs: 6
recording_noise: 0.002
duration_s: 8.0
sample_rate_hz: 200.0
three_experiment_fraction: 0.3
