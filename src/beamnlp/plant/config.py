"""Plant configs (docs/formats.md, section 5): a preset name or a mapping.

Accepted keys of the mapping (docs/formats.md, then the project's own):

```yaml
plant:
  preset: experimental           # experimental | example
  damping: thesis                # thesis | none
  modes: {integrals: thesis}     # or {integrals: exact, count: 6}
  # the project's own, all optional:
  hub_damping: 0.72              # lb in s, replaces the hub's viscous term
  modal_zeta: [0.0131, 0.00064]  # damping ratios of the first modes (others: D ~ 1/omega)
  beam: {length_in: 44.5, EI_lb_in2: 246.0, mass_per_length: 6.9e-5, hub_inertia: 0.0}
  motor: {drive: torque, input_gain: 0.7625, back_emf: 0.0}
  instruments: {pot_gain: 3.1831, half_thickness_in: 0.0156,
                bridge_gain: [0.01, 0.01, 0.01], gauge_positions: [0.0, 0.2164, 0.4964]}
```
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from ..config import Ctx, as_float, as_float_list, as_int, as_str, check_keys, load_yaml
from .model import PRESETS, BeamParams, Instruments, MotorParams, Plant, preset

PLANT_KEYS = {"preset", "damping", "modes", "hub_damping", "modal_zeta", "beam", "motor",
              "instruments", "name"}
MAX_MODES = 60
#: plant files naming plant files: at most this many links
MAX_PLANT_CHAIN = 8


def plant_from_config(spec, ctx: Ctx, base_dir: Path | None = None, _chain: tuple = ()) -> Plant:
    """Build a Plant from a preset name, a path to a plant YAML, or a mapping.

    A plant file may name another plant file; a chain that comes back to a file already on
    it (a file naming itself, two naming each other) is a ConfigError naming the chain.
    """
    if isinstance(spec, str):
        if spec in PRESETS:
            return preset(spec)
        if spec.endswith((".yaml", ".yml")):
            return _plant_file(spec, ctx, base_dir, _chain)
        raise ctx.error(f"unknown preset {spec!r} (presets: {', '.join(PRESETS)})")
    check_keys(spec, PLANT_KEYS, ctx)
    name = as_str(spec.get("preset", "experimental"), ctx.sub("preset"))
    if name not in PRESETS:
        raise ctx.sub("preset").error(f"unknown preset {name!r} (presets: {', '.join(PRESETS)})")
    damping = as_str(spec.get("damping", "thesis"), ctx.sub("damping"), ("thesis", "none"))
    integrals, count = _modes(spec.get("modes", {"integrals": "thesis"}), ctx.sub("modes"))
    kw = _damping_overrides(spec, ctx)
    base = preset(name)
    if "beam" in spec:
        kw["beam_p"] = _beam(spec["beam"], ctx.sub("beam"), base.beam)
    if "motor" in spec:
        kw["motor"] = _motor(spec["motor"], ctx.sub("motor"), base.motor)
    if "instruments" in spec:
        kw["instruments"] = _instruments(spec["instruments"], ctx.sub("instruments"))
    plant = preset(name, integrals=integrals, count=count, damping=damping, **kw)
    if "name" in spec:
        plant = replace(plant, name=as_str(spec["name"], ctx.sub("name")))
    return plant


def _plant_file(spec: str, ctx: Ctx, base_dir: Path | None, _chain: tuple) -> Plant:
    """The plant of a plant YAML (its ``plant:`` mapping, or the whole file), relative to
    ``base_dir``; refuses a cycle of files or a chain longer than MAX_PLANT_CHAIN."""
    path = Path(spec) if base_dir is None else (base_dir / spec)
    try:
        real = path.resolve()
    except (OSError, RuntimeError):
        real = path.absolute()
    if real in _chain or len(_chain) >= MAX_PLANT_CHAIN:
        names = " -> ".join(str(p) for p in _chain + (real,))
        raise ctx.error(f"plant files name each other in a cycle (or a chain longer than "
                        f"{MAX_PLANT_CHAIN}): {names}")
    data = load_yaml(path)
    inner = data.get("plant", data)
    return plant_from_config(inner, Ctx(path, "plant" if "plant" in data else ""),
                             path.parent, _chain + (real,))


def _modes(modes, mctx: Ctx):
    """``modes``: (integrals thesis | exact, mode count); the thesis's integrals have 3 modes."""
    check_keys(modes, {"integrals", "count"}, mctx)
    integrals = as_str(modes.get("integrals", "thesis"), mctx.sub("integrals"), ("thesis", "exact"))
    count = 3
    if "count" in modes:
        count = as_int(modes["count"], mctx.sub("count"), min=1, max=MAX_MODES)
        if integrals == "thesis" and count != 3:
            raise mctx.sub("count").error("the thesis's tabulated integrals have exactly 3 modes; "
                                          "use integrals: exact for another count")
    return integrals, count


def _damping_overrides(spec: dict, ctx: Ctx) -> dict:
    """The project's own damping keys as ``preset`` keywords: hub_damping, zeta (modal_zeta)."""
    kw = {}
    if "hub_damping" in spec:
        kw["hub_damping"] = as_float(spec["hub_damping"], ctx.sub("hub_damping"), min=0.0)
    if "modal_zeta" in spec:
        z = as_float_list(spec["modal_zeta"], ctx.sub("modal_zeta"))
        if not z or any(v < 0 for v in z):
            raise ctx.sub("modal_zeta").error("must be a non-empty list of ratios >= 0")
        kw["zeta"] = tuple(z)
    return kw


def _beam(spec, bctx: Ctx, default: BeamParams) -> BeamParams:
    """``beam``: the preset's beam with the given keys replaced (hub_inertia default 0)."""
    b = check_keys(spec, {"length_in", "EI_lb_in2", "mass_per_length", "hub_inertia"}, bctx)
    return BeamParams(
        length=as_float(b.get("length_in", default.length), bctx.sub("length_in"), min=1e-9),
        EI=as_float(b.get("EI_lb_in2", default.EI), bctx.sub("EI_lb_in2"), min=1e-12),
        mass_per_length=as_float(b.get("mass_per_length", default.mass_per_length),
                                 bctx.sub("mass_per_length"), min=1e-15),
        hub_inertia=as_float(b.get("hub_inertia", 0.0), bctx.sub("hub_inertia"), min=0.0))


def _motor(spec, mc: Ctx, default: MotorParams) -> MotorParams:
    """``motor``: the preset's motor with the given keys replaced."""
    m = check_keys(spec, {"drive", "input_gain", "back_emf"}, mc)
    return MotorParams(
        drive=as_str(m.get("drive", default.drive), mc.sub("drive"), ("torque", "voltage")),
        input_gain=as_float(m.get("input_gain", default.input_gain), mc.sub("input_gain")),
        back_emf=as_float(m.get("back_emf", default.back_emf), mc.sub("back_emf"), min=0.0))


def _instruments(spec, ic: Ctx) -> Instruments:
    """``instruments``: the default instruments with the given keys replaced; one bridge gain
    stands for all three gauges; gauge positions are x/L in [0, 1]."""
    i = check_keys(spec, {"pot_gain", "half_thickness_in", "bridge_gain", "gauge_positions"}, ic)
    d = Instruments()
    bg = i.get("bridge_gain", list(d.bridge_gain))
    if isinstance(bg, (int, float)) and not isinstance(bg, bool):
        bg = [bg] * 3
    pos = as_float_list(i.get("gauge_positions", list(d.gauge_positions)),
                        ic.sub("gauge_positions"), 3)
    if any(p < 0 or p > 1 for p in pos):
        raise ic.sub("gauge_positions").error("positions are x/L and must lie in [0, 1]")
    return Instruments(
        pot_gain=as_float(i.get("pot_gain", d.pot_gain), ic.sub("pot_gain")),
        half_thickness=as_float(i.get("half_thickness_in", d.half_thickness),
                                ic.sub("half_thickness_in"), min=0.0),
        bridge_gain=tuple(as_float_list(bg, ic.sub("bridge_gain"), 3)),
        gauge_positions=tuple(pos))


def plant_to_config(plant: Plant) -> dict:
    """A mapping that ``plant_from_config`` turns back into the same plant (for presets)."""
    modes = ({"integrals": "thesis"} if plant.integrals == "thesis"
             else {"integrals": "exact", "count": int(plant.n_modes)})
    return {"preset": plant.name if plant.name in PRESETS else "experimental",
            "damping": plant.damping if plant.damping in ("thesis", "none") else "thesis",
            "modes": modes}
