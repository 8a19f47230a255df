# Thesis Ch. 7: example (voltage-driven, back EMF 100) system, full output feedback,
# minimum normalised sensitivity subject to Re(lambda) <= -2.5, with the thesis's constraint
# set (as configs/thesis/*): estimator poles in the window and the lowest pair kept oscillatory.
format: beamnlp-design/1
name: example
plant: example
controller: {structure: full}
constraints:
  max_real: -2.5
  estimator_window: [-55, -35]   # the thesis's estimator poles sit at -37 ... -50
  min_imag_lowest: 3.0   # below the lowest published pair, 3.34 (Table 7.2)
  # A physical limit instead of the gain bound: without it min PI drives the hub-rate gain
  # G_thdot onto the solver's |G| <= 100 (PI keeps falling as it grows; the slew's command and
  # torque do not grow with it, docs/nlp.md "Practical designs"). What grows is the feedback of
  # the estimated hub rate, i.e. the pot's noise on V_a. Budget: the H2 gain from pot noise to V_a
  # of the thesis's own method's design of this problem (the reference iterator from the small
  # start: 3323.5 V RMS per V/sqrt(Hz), PI 48.18), rounded up; the thesis gives no rating for this
  # system (it "does not have an actual physical counterpart", seed line 227)
  max_pot_noise_gain: 3330.0
objective: sensitivity
solver: ipopt
