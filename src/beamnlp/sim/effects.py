"""Unmodelled effects of docs/formats.md section 5, parsed into one frozen, validated object.

Vocabulary (each optional, any combination; units lb, in, s, V):

```yaml
effects:
  coulomb_friction: {torque_lb_in: 0.28125, stiction_lb_in: 0.3}  # stiction >= torque, default = torque
  hub_damping: {c_lb_in_s: 1.8}          # replaces the hub's viscous coefficient (back EMF kept)
  modal_damping: {scale: 8.0}            # multiplies the beam's modal damping block
  actuator_saturation: {volts: 3.0}      # |amplifier input| limit, after the logged command
  time_delay: {seconds: 0.01}            # between the command and the amplifier
  sensor_noise: {volts_rms: 0.02, hum_60hz_volts: 0.03, hum_hz: 60.0}  # strain channels only
  unmodelled_modes: {count: 6}           # true beam: exact integrals with this many modes
  sensor_gain: {channel: ST1, scale: 1.3}   # or a list of such mappings
  input_offset: {volts: 0.05}            # constant bias on the amplifier input
```

Truth-only effects (test and benchmark "truth", NOT in the diagnosis vocabulary; only the
second simulator ``beamnlp.sim.ivp`` runs them, the engine refuses them):

```yaml
effects:
  slew_rate_limit: {volts_per_s: 40.0}   # the amplifier output follows its input at <= this rate
  backlash: {rad: 0.01, motor_inertia_ratio: 0.001, mesh_hz: 150.0, mesh_zeta: 0.1}
                                         # free play (total, rad) between a motor rotor (its
                                         # inertia added to the model's) and the hub
  mount_resonance: {freq_hz: 5.0, zeta: 0.02, coupling: 1.0}
                                         # the motor housing on a compliant mount (pot reads
                                         # hub minus housing angle)
```

``hum_60hz_volts`` is the hum's amplitude (peak volts, not rms); each strain channel gets
its own seeded random phase. ``volts_rms`` is the rms of the white part, drawn once per
internal integrator step and held over the step (band-limited at half the internal rate).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from ..config import Ctx, as_float, as_int, as_str, check_keys
from ..plant.config import MAX_MODES
from ..plant.model import CHANNELS

EFFECT_NAMES = ("coulomb_friction", "hub_damping", "modal_damping", "actuator_saturation",
                "time_delay", "sensor_noise", "unmodelled_modes", "sensor_gain", "input_offset")

#: truth-only effects: the ivp simulator's, for blind benchmark cases outside the vocabulary
TRUTH_EFFECT_NAMES = ("slew_rate_limit", "backlash", "mount_resonance")

_KEYS = {
    "slew_rate_limit": {"volts_per_s"},
    "backlash": {"rad", "motor_inertia_ratio", "mesh_hz", "mesh_zeta"},
    "mount_resonance": {"freq_hz", "zeta", "coupling"},
    "coulomb_friction": {"torque_lb_in", "stiction_lb_in"},
    "hub_damping": {"c_lb_in_s"},
    "modal_damping": {"scale"},
    "actuator_saturation": {"volts"},
    "time_delay": {"seconds"},
    "sensor_noise": {"volts_rms", "hum_60hz_volts", "hum_hz"},
    "unmodelled_modes": {"count"},
    "sensor_gain": {"channel", "scale"},
    "input_offset": {"volts"},
}


@dataclass(frozen=True)
class Effects:
    """The true plant's departures from the nominal model (all off by default)."""

    friction_lb_in: float = 0.0          #: kinetic Coulomb torque at the hub (lb in)
    stiction_lb_in: float = 0.0          #: breakaway torque (lb in), >= friction_lb_in
    hub_damping: float | None = None     #: hub viscous coefficient (lb in s), replaces the plant's
    modal_damping_scale: float = 1.0     #: multiplies C[1:, 1:]
    saturation_volts: float | None = None
    delay_s: float = 0.0
    noise_rms: float = 0.0               #: white noise on ST1..ST3 (V rms)
    hum_volts: float = 0.0               #: hum amplitude on ST1..ST3 (V peak)
    hum_hz: float = 60.0
    modes: int | None = None             #: exact-integral mode count of the true beam
    sensor_gain: dict = field(default_factory=dict)   #: channel -> scale
    offset_volts: float = 0.0
    # ---- truth-only effects (``beamnlp.sim.ivp`` only; see TRUTH_EFFECT_NAMES)
    slew_volts_per_s: float | None = None  #: amplifier slew-rate limit (V/s)
    backlash_rad: float = 0.0            #: total free play between motor and hub (rad)
    backlash_inertia_ratio: float = 0.001  #: motor rotor inertia (added) / the hub's M[0, 0]
    backlash_mesh_hz: float = 150.0      #: gear-mesh contact frequency (rotor against the hub's
    #: instantaneous inertia 1 / (M^-1)[0, 0], the beam's modes free)
    backlash_zeta: float = 0.1           #: gear-mesh contact damping ratio
    mount_hz: float | None = None        #: motor-mount resonance frequency (Hz)
    mount_zeta: float = 0.02
    mount_coupling: float = 1.0          #: the hub's M[0, 0] / the housing's inertia

    @property
    def truth_only(self) -> tuple:
        """Names of the truth-only effects that are on (empty for the vocabulary of docs/formats.md §5)."""
        on = []
        if self.slew_volts_per_s is not None:
            on.append("slew_rate_limit")
        if self.backlash_rad > 0.0:
            on.append("backlash")
        if self.mount_hz is not None:
            on.append("mount_resonance")
        return tuple(on)

    @property
    def friction(self) -> bool:
        return self.friction_lb_in > 0.0 or self.stiction_lb_in > 0.0

    @property
    def noisy(self) -> bool:
        return self.noise_rms > 0.0 or self.hum_volts > 0.0

    def without_noise(self) -> "Effects":
        from dataclasses import replace

        return replace(self, noise_rms=0.0, hum_volts=0.0)


def parse_effects(spec, ctx: Ctx | None = None) -> Effects:
    """Effects from the docs/formats.md section 5 mapping (None or {} = nominal). Errors name the key."""
    if isinstance(spec, Effects):
        return spec
    ctx = ctx or Ctx(None, "effects")
    if spec is None:
        return Effects()
    check_keys(spec, set(EFFECT_NAMES) | set(TRUTH_EFFECT_NAMES), ctx)
    kw = {}
    for name, val in spec.items():
        c = ctx.sub(name)
        if val is None:
            continue
        if name == "sensor_gain" and isinstance(val, list):
            items = val
        else:
            items = [val]
        for i, item in enumerate(items):
            ci = c.sub(i) if len(items) > 1 or isinstance(val, list) else c
            check_keys(item, _KEYS[name], ci)
            _one(name, item, ci, kw)
    if "friction_lb_in" in kw:
        st = kw.get("stiction_lb_in", kw["friction_lb_in"])
        if st < kw["friction_lb_in"]:
            raise ctx.sub("coulomb_friction").sub("stiction_lb_in").error(
                f"must be >= torque_lb_in ({kw['friction_lb_in']}), got {st}")
        kw["stiction_lb_in"] = st
    return Effects(**kw)


def _one(name, d, c, kw):
    def req(key, **lim):
        if key not in d:
            raise c.sub(key).error("missing required key")
        return as_float(d[key], c.sub(key), **lim)

    if name == "coulomb_friction":
        kw["friction_lb_in"] = req("torque_lb_in", min=0.0)
        if "stiction_lb_in" in d:
            kw["stiction_lb_in"] = as_float(d["stiction_lb_in"], c.sub("stiction_lb_in"), min=0.0)
    elif name == "hub_damping":
        kw["hub_damping"] = req("c_lb_in_s", min=0.0)
    elif name == "modal_damping":
        kw["modal_damping_scale"] = req("scale", min=0.0)
    elif name == "actuator_saturation":
        v = req("volts", min=0.0)
        if v <= 0:
            raise c.sub("volts").error("must be > 0")
        kw["saturation_volts"] = v
    elif name == "time_delay":
        kw["delay_s"] = req("seconds", min=0.0, max=10.0)
    elif name == "sensor_noise":
        kw["noise_rms"] = as_float(d.get("volts_rms", 0.0), c.sub("volts_rms"), min=0.0)
        kw["hum_volts"] = as_float(d.get("hum_60hz_volts", 0.0), c.sub("hum_60hz_volts"), min=0.0)
        kw["hum_hz"] = as_float(d.get("hum_hz", 60.0), c.sub("hum_hz"), min=0.0)
    elif name == "unmodelled_modes":
        if "count" not in d:
            raise c.sub("count").error("missing required key")
        kw["modes"] = as_int(d["count"], c.sub("count"), min=1, max=MAX_MODES)
    elif name == "sensor_gain":
        if "channel" not in d:
            raise c.sub("channel").error("missing required key")
        ch = as_str(d["channel"], c.sub("channel"), CHANNELS)
        sg = dict(kw.get("sensor_gain", {}))
        sg[ch] = req("scale")
        kw["sensor_gain"] = sg
    elif name == "input_offset":
        kw["offset_volts"] = req("volts")
    elif name == "slew_rate_limit":
        kw["slew_volts_per_s"] = _positive(req("volts_per_s"), c.sub("volts_per_s"))
    elif name == "backlash":
        kw["backlash_rad"] = _positive(req("rad", max=1.0), c.sub("rad"))
        for key, field_ in (("motor_inertia_ratio", "backlash_inertia_ratio"),
                            ("mesh_hz", "backlash_mesh_hz")):
            if key in d:
                kw[field_] = _positive(as_float(d[key], c.sub(key)), c.sub(key))
        if "mesh_zeta" in d:
            kw["backlash_zeta"] = as_float(d["mesh_zeta"], c.sub("mesh_zeta"), min=0.0, max=10.0)
    elif name == "mount_resonance":
        kw["mount_hz"] = _positive(req("freq_hz"), c.sub("freq_hz"))
        if "zeta" in d:
            kw["mount_zeta"] = as_float(d["zeta"], c.sub("zeta"), min=0.0, max=10.0)
        if "coupling" in d:
            kw["mount_coupling"] = _positive(as_float(d["coupling"], c.sub("coupling")), c.sub("coupling"))


def _positive(v: float, c: Ctx) -> float:
    import math

    if not (v > 0.0) or not math.isfinite(v):
        raise c.error(f"must be a finite number > 0, got {v}")
    return v


def effects_to_config(e: Effects) -> dict:
    """The docs/formats.md section 5 mapping of ``e`` (parse_effects(effects_to_config(e)) == e)."""
    out = {}
    if e.friction:
        out["coulomb_friction"] = {"torque_lb_in": e.friction_lb_in, "stiction_lb_in": e.stiction_lb_in}
    if e.hub_damping is not None:
        out["hub_damping"] = {"c_lb_in_s": e.hub_damping}
    if e.modal_damping_scale != 1.0:
        out["modal_damping"] = {"scale": e.modal_damping_scale}
    if e.saturation_volts is not None:
        out["actuator_saturation"] = {"volts": e.saturation_volts}
    if e.delay_s:
        out["time_delay"] = {"seconds": e.delay_s}
    if e.noisy:
        out["sensor_noise"] = {"volts_rms": e.noise_rms, "hum_60hz_volts": e.hum_volts, "hum_hz": e.hum_hz}
    if e.modes is not None:
        out["unmodelled_modes"] = {"count": e.modes}
    if e.sensor_gain:
        items = [{"channel": k, "scale": v} for k, v in e.sensor_gain.items()]
        out["sensor_gain"] = items[0] if len(items) == 1 else items
    if e.offset_volts:
        out["input_offset"] = {"volts": e.offset_volts}
    if e.slew_volts_per_s is not None:
        out["slew_rate_limit"] = {"volts_per_s": e.slew_volts_per_s}
    if e.backlash_rad > 0.0:
        out["backlash"] = {"rad": e.backlash_rad, "motor_inertia_ratio": e.backlash_inertia_ratio,
                           "mesh_hz": e.backlash_mesh_hz, "mesh_zeta": e.backlash_zeta}
    if e.mount_hz is not None:
        out["mount_resonance"] = {"freq_hz": e.mount_hz, "zeta": e.mount_zeta,
                                  "coupling": e.mount_coupling}
    return out
