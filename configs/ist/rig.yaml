# beamnlp ist: calibration and diagnosis of the IST flexible-joint rig (docs/ist.md).
# Paths are relative to this file.
format: beamnlp-ist/1
data_dir: data                 # the three runs and their MIT licence, copied from ../shared/data/ist-flexible-joint
trim:                       # start-up transient: drop the first seconds of every run
  rule: speed_settled       # speed_settled: from the square run's half-period shaft speeds | seconds
  tolerance: 0.03           # relative; each sign's speed stays within this of its late median
  # seconds: 10.0           # with rule: seconds
clip:                       # the gauge's +-10 V converter range
  tolerance_v: 0.009765625  # within 2 LSB of the rail = clipped
  guard_samples: 2          # also drop this many samples either side of a clipped stretch
  max_fraction: 0.5         # a channel clipped more than this is excluded whole
model:
  plant: plant.yaml         # the rig's plant config: start values of the calibration
  modes: 2                  # bar modes (exact integrals); mode 2 sits near the 25 Hz Nyquist
calibration:
  run: prbs                 # the run the linear model is fitted on
  validate: [square, saw]   # validated by simulation on these
diagnosis:
  fit: [prbs, saw]          # saw: the only run whose input sweeps amplitude (deadband visible)
  holdout: [square]         # square: its slow drift tests any sign asymmetry fitted elsewhere
# executor:                 # where the calibration and input-model batches run (docs/batches.md);
#   workers: 2              # default: --workers/--scheduler, then $BEAMNLP_WORKERS, else the cores
