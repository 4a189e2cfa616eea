"""Press exports (one CSV per compaction, a TOML beside them) -> a compaction data set.

The layout is in ``docs/csv-import.md``: columns ``time_s, upper_punch_force_N,
lower_punch_force_N, punch_gap_mm, radial_pressure_MPa`` (the punch forces become
stresses with the die area), and ``dataset.toml`` with the formulation's and each
tablet's values in mm, mg, MPa, N. Optionally per compaction the peak ejection force
(``F_ejection_max_N``) and an ejection curve (``eject_file``: columns
:data:`EJECT_CSV_COLUMNS`). Every fault is one line naming the file, the line or key and
the value in the file's units.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import tomllib
from pathlib import Path
from typing import Annotated

import numpy as np
import xarray as xr
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from screening.data.dataset import (
    DIE_RANGE,
    FORCE_MAX,
    LENGTH_RANGE,
    RHO_M_MAX,
    STRESS_MAX,
    TRUE_DENSITY_RANGE,
    Compaction,
    _Label,
    check_curve,
    die_area,
    make_dataset,
)
from screening.errors import UserError
from screening.io.composition import SUM_TOLERANCE
from screening.io.toml_errors import describe

CSV_COLUMNS = {
    # column -> (field, to SI); the punch forces become stresses with the die area
    "time_s": "time",
    "upper_punch_force_N": "sigma_top",
    "lower_punch_force_N": "sigma_bottom",
    "punch_gap_mm": "height",
    "radial_pressure_MPa": "sigma_r",
}
EJECT_CSV_COLUMNS = {
    # the optional ejection curve of one compaction (eject_file): column -> field
    "eject_travel_mm": "eject_travel",
    "ejection_force_N": "eject_force",
}
EJECT_CSV_SENSOR = "radial_pressure_MPa"  # optional in eject_file: the sensor while ejecting
MM, MG, MPA = 1e-3, 1e-6, 1e6

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class CompactionEntry(_Strict):
    """One compaction in the TOML: its CSV file and the tablet's measurements."""

    file: str
    mass_mg: Positive
    out_height_mm: Positive
    out_diameter_mm: Positive
    F_radial_max_N: Positive | None = None
    F_axial_max_N: Positive | None = None
    F_ejection_max_N: Annotated[float, Field(ge=0, lt=FORCE_MAX, allow_inf_nan=False)] | None \
        = None
    eject_file: str | None = None


Density = Annotated[float, Field(gt=0, lt=RHO_M_MAX, allow_inf_nan=False)]


class TabletEntry(_Strict):
    """One tablet (target density or pressure) in the TOML: its replicate compactions."""

    target_density: Density | None = None
    target_pressure_MPa: Positive | None = None
    compactions: list[CompactionEntry] = Field(min_length=1)

    @model_validator(mode="after")
    def _one_target(self):
        if self.target_density is not None and self.target_pressure_MPa is not None:
            raise ValueError("give at most one of target_density and target_pressure_MPa")
        return self


class DatasetFile(_Strict):
    """The TOML beside the CSV files (layout in docs/csv-import.md)."""

    name: str | None = None
    source: str | None = None
    true_density_kg_m3: Positive
    die_diameter_mm: Positive
    sensor_height_mm: Annotated[float, Field(ge=0, allow_inf_nan=False)]
    double_ended: bool
    fill_density: Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)] | None = None
    composition: dict[str, Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]] = Field(
        min_length=1)
    tablets: list[TabletEntry] = Field(min_length=1)

    @field_validator("composition")
    @classmethod
    def _sums_to_one(cls, comp):
        total = sum(comp.values())
        if abs(total - 1) > SUM_TOLERANCE:
            raise ValueError(f"fractions sum to {total:.6g}, not 1 ({comp})")
        return comp

    @model_validator(mode="after")
    def _consistent(self):
        kinds = {("density" if t.target_density is not None else
                  "pressure" if t.target_pressure_MPa is not None else None)
                 for t in self.tablets}
        if len(kinds) > 1:
            raise ValueError("give the same kind of target (target_density or "
                             "target_pressure_MPa) for every tablet, or none")
        return self


def _find_toml(directory: Path) -> Path:
    if directory.is_file():
        return directory
    if not directory.is_dir():
        raise UserError(f"{directory}: no such directory")
    default = directory / "dataset.toml"
    if default.is_file():
        return default
    found = sorted(directory.glob("*.toml"))
    if len(found) == 1:
        return found[0]
    if not found:
        raise UserError(f"{directory}: no TOML file (dataset.toml) describing the CSV files")
    raise UserError(f"{directory}: several TOML files {[p.name for p in found]} and no "
                    f"dataset.toml; name the one to use")


def read_dataset_toml(path: Path) -> DatasetFile:
    """Parse and validate the TOML of a CSV directory."""
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: not valid TOML ({exc})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot read ({exc})") from None
    try:
        return DatasetFile.model_validate(raw)
    except ValidationError as exc:
        raise UserError(describe(path, exc, raw)) from None


def read_press_csv(path: Path, columns=CSV_COLUMNS,
                   optional=()) -> tuple[dict[str, np.ndarray], int]:
    """The five columns of one press export (or ``columns``, and those of ``optional``
    that the header has) as float arrays in the file's units, keyed by column name; empty
    cells are NaN, trailing empty rows dropped. Also returns the line number of the
    first data row (for messages)."""
    if not path.is_file():
        raise UserError(f"{path}: no such CSV file")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot read ({exc})") from None
    try:
        dialect = csv.Sniffer().sniff(text[:4096], delimiters=",;\t")
    except csv.Error:
        dialect = csv.excel
    rows = list(csv.reader(text.splitlines(), dialect))
    first = next((i for i, row in enumerate(rows) if any(c.strip() for c in row)), None)
    if first is None:
        raise UserError(f"{path}: empty CSV file")
    header = [c.strip() for c in rows[first]]
    index = {}
    for col in list(columns) + [c for c in optional if c in header]:
        if col not in header:
            raise UserError(f"{path}: missing column '{col}' (header: {header})")
        if header.count(col) > 1:
            raise UserError(f"{path}: column '{col}' appears {header.count(col)} times")
        index[col] = header.index(col)
    body = rows[first + 1:]
    while body and not any(c.strip() for c in body[-1]):
        body.pop()
    out = {col: np.full(len(body), np.nan) for col in index}
    for i, row in enumerate(body):
        line = first + 2 + i
        for col, j in index.items():
            cell = row[j].strip() if j < len(row) else ""
            if cell == "" or cell.lower() == "nan":
                continue
            try:
                out[col][i] = float(cell)
            except ValueError:
                raise UserError(f"{path}: line {line}, column '{col}' = {cell!r} is not a "
                                f"number") from None
    return out, first + 2


def _csv_labels(area: float) -> dict[str, _Label]:
    force = {k: _Label(f"column '{col}'", area, "N",
                       "is the column in kN instead of N?",
                       "is the column in a unit other than N?")
             for col, k in CSV_COLUMNS.items() if k in ("sigma_top", "sigma_bottom")}
    return {
        **force,
        "time": _Label("column 'time_s'", 1.0, "s"),
        "height": _Label("column 'punch_gap_mm'", 1 / MM, "mm",
                         "the column looks like metres, not millimetres",
                         "the column looks like micrometres, not millimetres"),
        "sigma_r": _Label("column 'radial_pressure_MPa'", 1 / MPA, "MPa",
                          "is the column in GPa instead of MPa?",
                          "the column looks like Pa (or kPa), not MPa"),
    }


def _read_eject_csv(path: Path, what: str, key: str) -> dict[str, np.ndarray]:
    """The ejection curve of one compaction (columns :data:`EJECT_CSV_COLUMNS`) in SI
    units: ``eject_travel`` (m) and ``eject_force`` (N), and, where the file has the
    column :data:`EJECT_CSV_SENSOR`, the die-wall sensor ``eject_sigma_r`` (Pa)."""
    if not path.is_file():
        raise UserError(f"{what}: no such CSV file ({path})")
    cols, row0 = read_press_csv(path, EJECT_CSV_COLUMNS, optional=(EJECT_CSV_SENSOR,))
    here = f"{path} ({key}.eject_file)"
    ok = np.isfinite(cols["eject_travel_mm"]) & np.isfinite(cols["ejection_force_N"])
    if not ok.all():
        i = int(np.argmin(ok))
        raise UserError(f"{here}: line {i + row0}: empty cell in column(s) "
                        f"{[c for c in EJECT_CSV_COLUMNS if not np.isfinite(cols[c][i])]}")
    if ok.size < 2:
        raise UserError(f"{here}: {ok.size} samples; an ejection curve needs at least 2")
    travel, force = cols["eject_travel_mm"], cols["ejection_force_N"]
    if np.abs(travel).max() * MM > LENGTH_RANGE[1]:
        i = int(np.argmax(np.abs(travel)))
        raise UserError(f"{here}: column 'eject_travel_mm' = {travel[i]!r} mm at line "
                        f"{i + row0} is beyond {LENGTH_RANGE[1] / MM:g} mm; is it in "
                        "micrometres?")
    if np.abs(force).max() >= FORCE_MAX:
        i = int(np.argmax(np.abs(force)))
        raise UserError(f"{here}: column 'ejection_force_N' = {force[i]!r} N at line "
                        f"{i + row0} is beyond {FORCE_MAX:g} N; is it in N?")
    out = {"eject_travel": travel * MM, "eject_force": force}
    if EJECT_CSV_SENSOR in cols:
        sr = cols[EJECT_CSV_SENSOR]
        if not np.isfinite(sr).all():
            i = int(np.argmin(np.isfinite(sr)))
            raise UserError(f"{here}: line {i + row0}: empty cell in column "
                            f"'{EJECT_CSV_SENSOR}' (give the sensor on every sample or "
                            "leave the column out)")
        if np.abs(sr).max() * MPA >= STRESS_MAX:
            i = int(np.argmax(np.abs(sr)))
            raise UserError(f"{here}: column '{EJECT_CSV_SENSOR}' = {sr[i]!r} MPa at line "
                            f"{i + row0} is beyond {STRESS_MAX / MPA:g} MPa; is it in MPa?")
        out["eject_sigma_r"] = sr * MPA
    return out


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def import_csv(directory) -> xr.Dataset:
    """Read a directory of press exports (one CSV per compaction) and the TOML beside them
    (``dataset.toml``, or the only ``*.toml``; ``directory`` may also be the TOML file) into a
    validated data set in SI units. Layout: ``docs/csv-import.md``."""
    toml_path = _find_toml(Path(directory))
    spec = read_dataset_toml(toml_path)
    base = toml_path.parent
    die = spec.die_diameter_mm * MM
    where_toml = str(toml_path)
    if not DIE_RANGE[0] <= die <= DIE_RANGE[1]:
        raise UserError(f"{where_toml}: 'die_diameter_mm' = {spec.die_diameter_mm!r} mm outside "
                        f"[{DIE_RANGE[0] / MM:g}, {DIE_RANGE[1] / MM:g}] mm; is it in metres?")
    if not TRUE_DENSITY_RANGE[0] <= spec.true_density_kg_m3 <= TRUE_DENSITY_RANGE[1]:
        raise UserError(f"{where_toml}: 'true_density_kg_m3' = {spec.true_density_kg_m3!r} "
                        f"outside {list(TRUE_DENSITY_RANGE)} kg m-3; is it in g cm-3?")
    if spec.sensor_height_mm * MM > LENGTH_RANGE[1]:
        raise UserError(f"{where_toml}: 'sensor_height_mm' = {spec.sensor_height_mm!r} mm is above "
                        f"{LENGTH_RANGE[1] / MM:g} mm; is it in micrometres?")
    area = die_area(die)
    labels = _csv_labels(area)
    tablets, inputs, seen = [], {str(toml_path): {"sha256": _sha256(toml_path)}}, {}
    for t, tab in enumerate(spec.tablets):
        reps = []
        for r, entry in enumerate(tab.compactions):
            key = f"tablets[{t}].compactions[{r}]"
            path = (base / entry.file)
            if path.resolve() in seen:
                raise UserError(f"{where_toml}: '{key}.file' = {entry.file!r} is also "
                                f"{seen[path.resolve()]}")
            seen[path.resolve()] = key
            if not path.is_file():
                raise UserError(f"{where_toml}: '{key}.file' = {entry.file!r}: no such CSV file "
                                f"({path})")
            cols, row0 = read_press_csv(path)
            curve = {field_: cols[col] * (1 / area if field_ in ("sigma_top", "sigma_bottom")
                                          else {"time": 1.0, "height": MM,
                                                "sigma_r": MPA}[field_])
                     for col, field_ in CSV_COLUMNS.items()}
            here = f"{path} ({key})"
            n = check_curve(curve, here, labels, row0=row0, index_name="line")
            if n < curve["time"].size:
                # trailing NaN rows in a CSV: a partial last row is a NaN in the curve
                tail = {col: cols[col][n:] for col in CSV_COLUMNS}
                bad = [col for col, v in tail.items() if np.isfinite(v).any()]
                if bad:
                    raise UserError(f"{here}: empty cells in column(s) {bad} near the end")
                raise UserError(f"{here}: empty cells in the last rows (line {row0 + n})")
            mass = entry.mass_mg * MG
            rho_m = mass / (spec.true_density_kg_m3 * area * curve["height"])
            if rho_m.max() >= RHO_M_MAX:
                i = int(np.argmax(rho_m))
                raise UserError(f"{here}: in-die relative density mass / (true density x die "
                                f"volume) reaches {rho_m[i]:.6g} at line {i + row0} (punch gap "
                                f"{curve['height'][i] / MM:.6g} mm, {where_toml} "
                                f"'{key}.mass_mg' = {entry.mass_mg!r}); check the units of "
                                f"mass_mg, punch_gap_mm and true_density_kg_m3")
            for k, v in (("out_height_mm", entry.out_height_mm),
                         ("out_diameter_mm", entry.out_diameter_mm)):
                if not LENGTH_RANGE[0] <= v * MM <= LENGTH_RANGE[1]:
                    raise UserError(f"{where_toml}: '{key}.{k}' = {v!r} mm outside "
                                    f"[{LENGTH_RANGE[0] / MM:g}, {LENGTH_RANGE[1] / MM:g}] mm; "
                                    f"is it in metres or micrometres?")
            if not 0.8 <= entry.out_diameter_mm / spec.die_diameter_mm <= 1.25:
                raise UserError(f"{where_toml}: '{key}.out_diameter_mm' = "
                                f"{entry.out_diameter_mm!r} mm is not close to die_diameter_mm "
                                f"= {spec.die_diameter_mm!r}")
            inputs[str(path)] = {"sha256": _sha256(path)}
            eject = {}
            if entry.eject_file is not None:
                eject = _read_eject_csv(base / entry.eject_file, f"{where_toml}: "
                                        f"'{key}.eject_file' = {entry.eject_file!r}", key)
                inputs[str(base / entry.eject_file)] = {
                    "sha256": _sha256(base / entry.eject_file)}
            reps.append(Compaction(
                **curve, mass=mass, out_height=entry.out_height_mm * MM,
                out_diameter=entry.out_diameter_mm * MM,
                F_radial_max=math.nan if entry.F_radial_max_N is None else entry.F_radial_max_N,
                F_axial_max=math.nan if entry.F_axial_max_N is None else entry.F_axial_max_N,
                F_ejection_max=(math.nan if entry.F_ejection_max_N is None
                                else entry.F_ejection_max_N), **eject,
            ))
        tablets.append(reps)
    target = kind = None
    if spec.tablets[0].target_density is not None:
        target, kind = [t.target_density for t in spec.tablets], "density"
    elif spec.tablets[0].target_pressure_MPa is not None:
        target, kind = [t.target_pressure_MPa * MPA for t in spec.tablets], "pressure"
    ds = make_dataset(
        tablets, true_density=spec.true_density_kg_m3, die_diameter=die,
        sensor_height=spec.sensor_height_mm * MM,
        composition=spec.composition, double_ended=spec.double_ended, target=target,
        target_kind=kind, fill_density=spec.fill_density, name=spec.name,
        data_source=spec.source, where=where_toml,
    )
    ds.attrs["provenance"] = json.dumps(
        {"built_by": "tabletscreen import-csv", "inputs": inputs}, sort_keys=True)
    return ds
