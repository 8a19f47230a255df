# The IST flexible-joint rig's plant (beamnlp.plant.config keys; units lb, in, s, rad, V).
# A flexible bar (L = 38.54 cm) clamped to the shaft of a geared DC motor driven through a
# voltage amplifier: torque = input_gain * Va - back_emf * theta'. The physical values are
# unknown; these are the START values of the calibration (beamnlp ist), built from
# beamnlp.rigs.ist.RigParams() = velocity gain 1.3 rad/s/V, time constant 0.05 s,
# clamped-free bar frequency 22 rad/s, modal damping 0.05, gauge scale 1 (README's Ke),
# reflected gearbox + motor inertia 10 x the bar's m L^3 / 3.
# Only ratios are identifiable from u -> (pot, gauge): mass_per_length is a fixed nominal
# value and EI, hub_inertia, input_gain and back_emf scale with it.
plant:
  name: ist-flexible-joint
  preset: example              # the voltage-driven kind of actuator (docs/presets.md "example system")
  damping: none                # no thesis damping: the back EMF is the hub's damping
  hub_damping: 0.0
  modal_zeta: [0.05, 0.05]
  modes: {integrals: exact, count: 2}
  beam:
    length_in: 15.173228346456693      # 38.54 cm
    EI_lb_in2: 143.18743931404757      # from omega_clamped = (1.8751)^2 sqrt(EI / (m L^4))
    mass_per_length: 6.9e-05           # nominal (scale convention)
    hub_inertia: 0.8034554798052902    # gearbox + motor inertia reflected to the shaft
  motor:
    drive: voltage
    input_gain: 22.9788267224313       # lb in / V
    back_emf: 17.676020555716384       # lb in s (K_T K_B / R_a through the gearbox)
  instruments:
    pot_gain: 1.676295480195504        # (180/pi) / 34.18 V/rad  (README: theta = 34.18 deg/V * volts)
    half_thickness_in: 0.0156
    # alpha = Ke * volts with Ke = -3.307 deg/V for the first mode's static shape
    # (beamnlp.rigs.ist.ke_bridge_gain); ST2 and ST3 are not fitted on this rig
    bridge_gain: [0.004792819576536038, 0.004792819576536038, 0.004792819576536038]
    gauge_positions: [0.0, 0.2164, 0.4964]
