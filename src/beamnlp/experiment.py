"""Experiment files (docs/formats.md, section 3, ``beamnlp-experiment/1``): a YAML and the CSV it names.

Readers reject, with one message naming the file and the row or key: a missing or
non-monotonic ``t``, NaN or non-numeric cells, unknown channels, a missing CSV, an unknown
preset, gains with unknown names. Readers never write to the input files.
"""
from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from .config import Ctx, as_float, as_float_list, as_int, as_str, check_keys, load_yaml, read_text
from .errors import DataError
from .loop.closedloop import SHORT, all_gain_names
from .plant.config import plant_from_config
from .plant.model import CHANNELS, Plant

FORMAT = "beamnlp-experiment/1"
COLUMNS = ("t", "Va") + CHANNELS
EXPERIMENT_KEYS = {"format", "name", "plant", "controller", "initial", "reference", "data",
                   "notes", "excluded"}


@dataclass
class Experiment:
    """One test: the plant it ran on, the law that ran, its initial state, and the record.

    ``gains`` is None for ``controller: open_loop`` (the logged Va drives the model).
    ``mask`` marks samples per channel that are usable (False = excluded, e.g. clipped).
    """

    name: str
    plant: Plant
    plant_spec: object
    gains: dict | None
    g2: float
    t: np.ndarray
    channels: dict                     # name -> array (V); includes "Va" when logged
    initial: dict = field(default_factory=dict)
    reference_deg: float = 0.0
    mask: dict = field(default_factory=dict)
    source: Path | None = None
    notes: str = ""
    #: optional reference shaper (rad/s): the set point is approached along the third-order
    #: shaped path of ``beamnlp.loop.prefilter`` started at the initial angle (None = a step)
    reference_shaper: float | None = None

    @property
    def open_loop(self) -> bool:
        return self.gains is None

    @property
    def outputs(self) -> list:
        """Recorded measurement channels (not Va)."""
        return [c for c in CHANNELS if c in self.channels]

    def initial_state(self) -> tuple:
        """(q0, qdot0) in the plant's coordinates, from theta_deg or explicit q/qdot."""
        n = self.plant.n
        q = np.zeros(n)
        qd = np.zeros(n)
        if "q" in self.initial:
            q[:len(self.initial["q"])] = self.initial["q"]
        if "qdot" in self.initial:
            qd[:len(self.initial["qdot"])] = self.initial["qdot"]
        if "theta_deg" in self.initial:
            q[0] = math.radians(self.initial["theta_deg"])
        return q, qd

    def channel_mask(self, c: str) -> np.ndarray:
        return self.mask.get(c, np.ones(len(self.t), dtype=bool))


#: the longest CSV cell read (characters); a longer one is refused, not parsed
MAX_CSV_CELL = 1000
#: at most this many samples per experiment CSV
MAX_CSV_ROWS = 5_000_000
#: the largest magnitude of a CSV cell (volts, seconds): a larger one is a corrupt cell, and
#: 1e308 overflowed the figures (matplotlib's tick formatter) after the whole diagnosis
MAX_CSV_ABS = 1e12


def _read_csv(path: Path):
    path = Path(path)
    text = read_text(path, what="data file", error=DataError)
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next(reader)
    except StopIteration:
        raise DataError("empty file: a header row is required", file=str(path), row=1)
    except csv.Error as exc:
        raise DataError(f"not a readable CSV ({exc})", file=str(path), row=1)
    header = [h.strip() for h in header]
    if "t" not in header:
        raise DataError("missing column 't'", file=str(path), row=1)
    for h in header:
        if h not in COLUMNS:
            shown = h if len(h) <= 40 else h[:37] + "..."
            raise DataError(f"unknown channel {shown!r} (allowed: {', '.join(COLUMNS)})",
                            file=str(path), row=1)
    if len(set(header)) != len(header):
        raise DataError("duplicate column", file=str(path), row=1)
    rows = []
    lineno = 1
    try:
        for lineno, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise DataError(f"expected {len(header)} cells, got {len(row)}", file=str(path), row=lineno)
            if len(rows) >= MAX_CSV_ROWS:
                raise DataError(f"more than {MAX_CSV_ROWS} samples", file=str(path), row=lineno)
            vals = []
            for h, cell in zip(header, row):
                if len(cell) > MAX_CSV_CELL:
                    raise DataError(f"cell of {len(cell)} characters in column {h!r} (at most "
                                    f"{MAX_CSV_CELL})", file=str(path), row=lineno)
                try:
                    if "_" in cell:          # Python's float() reads "1_000"; a CSV number does not
                        raise ValueError(cell)
                    v = float(cell)
                except ValueError:
                    raise DataError(f"non-numeric cell {cell[:40]!r} in column {h!r}", file=str(path), row=lineno)
                if not math.isfinite(v):
                    raise DataError(f"NaN or infinite cell in column {h!r}", file=str(path), row=lineno)
                if abs(v) > MAX_CSV_ABS:
                    raise DataError(f"cell {cell[:40]!r} in column {h!r} is beyond +-{MAX_CSV_ABS:g}",
                                    file=str(path), row=lineno)
                vals.append(v)
            rows.append((lineno, vals))
    except csv.Error as exc:     # e.g. a cell beyond csv's own field limit
        raise DataError(f"not a readable CSV ({exc})", file=str(path), row=lineno + 1)
    if len(rows) < 2:
        raise DataError("needs at least two samples", file=str(path))
    arr = np.array([v for _, v in rows])
    t = arr[:, header.index("t")]
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        raise DataError("column 't' is not increasing", file=str(path), row=rows[bad[0] + 1][0])
    return {h: arr[:, i] for i, h in enumerate(header)}


read_csv = _read_csv


def parse_gains(raw, gc: Ctx) -> dict:
    """``controller.gains``: names of the thesis's law (absent gains are 0, G_sys defaults to 1)."""
    raw = raw or {}
    if not isinstance(raw, dict):
        raise gc.error("must be a mapping of gain names to numbers")
    known = all_gain_names()
    gains = {}
    for k, v in raw.items():
        if k not in known:
            raise gc.sub(k).error(f"unknown gain name (known: {', '.join(known)})")
        gains[k] = as_float(v, gc.sub(k))
    gains.setdefault("G_sys", 1.0)
    return gains


def parse_initial(init, ic: Ctx, plant: Plant) -> dict:
    """``initial: {theta_deg, q, qdot}`` (q, qdot in the plant's modal coordinates)."""
    init = init or {}
    check_keys(init, {"theta_deg", "q", "qdot"}, ic)
    initial = {}
    if "theta_deg" in init:
        initial["theta_deg"] = as_float(init["theta_deg"], ic.sub("theta_deg"))
    for k in ("q", "qdot"):
        if k in init:
            initial[k] = as_float_list(init[k], ic.sub(k))
            if len(initial[k]) > plant.n:
                raise ic.sub(k).error(f"has {len(initial[k])} entries; the plant has {plant.n} coordinates")
    return initial


def parse_excluded(excl, xc: Ctx, ns: int) -> dict:
    """Sample masks from ``excluded: {channel: [[start_row, stop_row), ...]}`` (False = excluded)."""
    excl = excl or {}
    check_keys(excl, set(COLUMNS[1:]), xc)
    mask = {}
    for c, ranges in excl.items():
        m = np.ones(ns, dtype=bool)
        if not isinstance(ranges, list):
            raise xc.sub(c).error("must be a list of [start_row, stop_row) index pairs")
        for i, pair in enumerate(ranges):
            pc = xc.sub(c).sub(i)
            if not (isinstance(pair, list) and len(pair) == 2):
                raise pc.error("must be [start_row, stop_row)")
            a = as_int(pair[0], pc.sub(0), min=0)     # sample indices count from 0, never from the end
            b = as_int(pair[1], pc.sub(1), min=0)
            if a > b:
                raise pc.error(f"must be [start_row, stop_row) with start <= stop, got [{a}, {b}]")
            if a >= ns and ns:
                raise pc.error(f"starts at sample {a}; the record has {ns} samples (0 ... {ns - 1})")
            m[a:b] = False
        mask[c] = m
    return mask


def resolve_data(base: Path, name, ctx: Ctx, allow_outside: bool = False) -> Path:
    """The file a ``data:`` key names: relative to the config's folder and inside it.

    Absolute paths and ``..`` escapes are refused (ConfigError naming the key) unless
    ``allow_outside`` (``--allow-outside-data``).
    """
    name = as_str(name, ctx)
    if not name or "\x00" in name:
        raise ctx.error("must name a CSV file")
    p = Path(name)
    target = base / p
    if allow_outside:
        return target
    if p.is_absolute():
        raise ctx.error(f"absolute path {name!r}: data files are named relative to the config's "
                        "folder (--allow-outside-data to allow it)")
    try:
        inside = target.resolve().is_relative_to(base.resolve())
    except (OSError, RuntimeError):
        inside = False
    if not inside:
        raise ctx.error(f"{name!r} is outside the config's folder {str(base)!r} "
                        "(--allow-outside-data to allow it)")
    return target


def check_some_sample_usable(mask: dict, channels, ctx: Ctx) -> None:
    """ConfigError when ``excluded`` leaves no usable sample on any recorded output channel."""
    outs = [c for c in CHANNELS if c in channels]
    if outs and all(c in mask and not np.any(mask[c]) for c in outs):
        raise ctx.error("every sample of every recorded channel is excluded: nothing to compare")


def load_experiment(path: str | Path, *, allow_outside_data: bool = False) -> Experiment:
    """Read and validate an experiment YAML and its CSV (``data:`` inside the YAML's folder
    unless ``allow_outside_data``)."""
    path = Path(path)
    ctx = Ctx(path)
    data = load_yaml(path)
    check_keys(data, EXPERIMENT_KEYS, ctx, required=("data",))
    if data.get("format", FORMAT) != FORMAT:
        raise ctx.sub("format").error(f"must be {FORMAT}")
    name = as_str(data.get("name", path.stem), ctx.sub("name"))
    plant_spec = data.get("plant", "experimental")
    plant = plant_from_config(plant_spec, ctx.sub("plant"), path.parent)
    ctl = data.get("controller", "open_loop")
    cc = ctx.sub("controller")
    g2 = 10.0
    if ctl == "open_loop":
        gains = None
    else:
        check_keys(ctl, {"gains", "g2"}, cc)
        g2 = as_float(ctl.get("g2", 10.0), cc.sub("g2"), min=1e-9)
        gains = parse_gains(ctl.get("gains"), cc.sub("gains"))
    initial = parse_initial(data.get("initial"), ctx.sub("initial"), plant)
    ref = data.get("reference", {}) or {}
    rc = ctx.sub("reference")
    check_keys(ref, {"theta_deg", "shaper_omega_rad_s"}, rc)
    ref_deg = as_float(ref.get("theta_deg", 0.0), rc.sub("theta_deg"))
    shaper = as_float(ref.get("shaper_omega_rad_s"), rc.sub("shaper_omega_rad_s"), min=1e-6,
                      allow_none=True)
    csv_path = resolve_data(path.parent, data["data"], ctx.sub("data"), allow_outside_data)
    cols = _read_csv(csv_path)
    t = cols.pop("t")
    if gains is None and "Va" not in cols:
        raise DataError("open_loop experiments need the logged 'Va' column", file=str(csv_path), row=1)
    mask = parse_excluded(data.get("excluded"), ctx.sub("excluded"), len(t))
    check_some_sample_usable(mask, cols, ctx.sub("excluded"))
    return Experiment(name=name, plant=plant, plant_spec=plant_spec, gains=gains, g2=g2, t=t,
                      channels=cols, initial=initial, reference_deg=ref_deg, mask=mask,
                      source=path, notes=str(data.get("notes", "")), reference_shaper=shaper)


def _ranges(mask: np.ndarray) -> list:
    """Index ranges [start, stop) where mask is False."""
    out, i, n = [], 0, len(mask)
    while i < n:
        if not mask[i]:
            j = i
            while j < n and not mask[j]:
                j += 1
            out.append([i, j])
            i = j
        else:
            i += 1
    return out


def write_experiment(exp: Experiment, out_dir: str | Path, name: str | None = None,
                     digits: int = 10) -> Path:
    """Write NAME.yaml and NAME.csv; returns the YAML path. Values keep ``digits`` significant digits."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = name or exp.name
    doc = {"format": FORMAT, "name": name, "plant": exp.plant_spec}
    if exp.gains is None:
        doc["controller"] = "open_loop"
    else:
        doc["controller"] = {"gains": {k: float(v) for k, v in exp.gains.items()}, "g2": float(exp.g2)}
    if exp.initial:
        doc["initial"] = {k: (list(map(float, v)) if isinstance(v, (list, tuple, np.ndarray)) else float(v))
                          for k, v in exp.initial.items()}
    doc["reference"] = {"theta_deg": float(exp.reference_deg)}
    if exp.reference_shaper is not None:
        doc["reference"]["shaper_omega_rad_s"] = float(exp.reference_shaper)
    doc["data"] = f"{name}.csv"
    excl = {c: _ranges(m) for c, m in exp.mask.items() if not np.all(m)}
    if excl:
        doc["excluded"] = excl
    if exp.notes:
        doc["notes"] = exp.notes
    ypath = out_dir / f"{name}.yaml"
    ypath.write_text(yaml.safe_dump(doc, sort_keys=False))
    cols = ["t"] + [c for c in ("Va",) + CHANNELS if c in exp.channels]
    fmt = f"{{:.{digits}g}}"
    with (out_dir / f"{name}.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        data = [exp.t] + [exp.channels[c] for c in cols[1:]]
        for row in zip(*data):
            w.writerow([fmt.format(v) for v in row])
    return ypath


def gains_for_structure(gains: dict):
    """(position, rate) channels implied by a gains mapping: position gains and estimators that are nonzero."""
    pos = tuple(c for c in CHANNELS if gains.get(f"G_{SHORT[c]}", 0.0) != 0.0)
    rate = tuple(c for c in CHANNELS if gains.get(f"G_est_{SHORT[c]}", 0.0) != 0.0)
    return pos, rate
