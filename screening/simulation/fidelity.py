"""The speed/accuracy trade: every fidelity level on the same press and card.

Each level (0-D point, 1-D column, FEM coarse / standard / fine) simulates loading to the
same peak pressure and unloading. Against the finest FEM it reports the wall time, the
L1 of the compaction curve (Eq 30) and the largest error of the von Mises field q after
unloading, relative to the largest q of the reference. The point model's q field is its
single (uniform) value, the column's is its slice profile, constant across the radius.

With ``eject=True`` every level that can eject does so after unloading (its wall time
then includes the ejection) and the table adds, per level, the risk read-out
(:func:`solver.fem.risk.risk_readout`, :data:`solver.schema.RISK_VARS`) and its error
against the finest FEM: relative (%) for forces, stresses, strengths, ratios and
recoveries, a difference (of a fraction of 1) for positions and the shear-yield fraction
(:data:`EJECT_ERROR_KIND`). The point model cannot eject (no die wall): it stays in the
table with ``can_eject = 0`` and NaN. The column ejects only while the tablet is wholly
in the die: its peak force is that of the breakaway, and what needs the exit or the free
tablet (the largest shear and tension, the recoveries, the shear-yield fraction) is NaN,
"cannot" in the printed table. The reference (the last level) must then be an FEM.
"""

from __future__ import annotations

import time

import numpy as np
import xarray as xr

from screening.data.l1 import l1_curves
from screening.errors import UserError
from solver.die.press import Press, Scene
from solver.fem.risk import risk_readout
from solver.schema import RISK_VARS
from solver.simulate import simulate

LEVELS = (("point", None), ("column", None), ("fem", "coarse"), ("fem", "standard"),
          ("fem", "fine"))
CANNOT_EJECT = {"point": "cannot eject: the 0-D model has no die wall"}
# how a read-out's error against the finest FEM is given: "rel" in % of its value,
# "abs" as the difference (positions r/R, z/h and volume fractions, which may be 0)
EJECT_ERROR_KIND = {k: "abs" if k.endswith(("_r_hat", "_z_hat")) or
                    k == "shear_yield_fraction_eject" else "rel" for k in RISK_VARS}
# the printed ejection table: column title, read-out
EJECT_COLUMNS = (("F_ej", "peak_eject_force"), ("sig_ej", "peak_eject_stress"),
                 ("sig_res", "residual_wall_stress"), ("capping", "capping_index"),
                 ("shear", "max_shear_eject"), ("tension", "max_tension_eject"),
                 ("yield f", "shear_yield_fraction_eject"),
                 ("rad rec", "radial_recovery"), ("ax rec", "axial_recovery"))


def q_field(res, z_hat, r_hat):
    """q after unloading on the (z_hat, r_hat) grid, Pa."""
    model = res.attrs["model"]
    if model == "fem":
        return res["q"].sel(field_stage="unload").interp(z_hat=z_hat, r_hat=r_hat).values
    if model == "point":
        q = float(abs(res["sigma_top"].values[-1] - res["sigma_r"].values[-1]))
        return np.full((z_hat.size, r_hat.size), q)
    prof = res.sel(stage_end="unload")
    z = prof["profile_z"].values
    zh = (z - z.min() + 0.5 * prof["profile_h"].values[0]) / float(res["height"].values[-1])
    q = np.abs(prof["profile_sigma_z"].values - prof["profile_sigma_r"].values)
    return np.repeat(np.interp(z_hat, zh, q)[:, None], r_hat.size, axis=1)


def parse_levels(text: str) -> tuple:
    """``point,column,coarse,8x8,...`` -> ``(("point", None), ("column", None), ("fem",
    "coarse"), ("fem", (8, 8)), ...)``; one line naming a word that is none of them."""
    out = []
    for word in (w.strip() for w in text.split(",")):
        if word in ("point", "column"):
            out.append((word, None))
        elif word in ("coarse", "standard", "fine", "finest"):
            out.append(("fem", word))
        else:
            nr, _, nz = word.partition("x")
            if not (nr.isdigit() and nz.isdigit() and 1 <= int(nr) <= 64
                    and 1 <= int(nz) <= 64):
                raise UserError(f"--levels: {word!r} is not point, column, coarse, standard, "
                                "fine, finest or an FEM mesh NRxNZ (1..64 each)")
            out.append(("fem", (int(nr), int(nz))))
    return tuple(out)


def check_levels(levels, eject: bool) -> None:
    """Refuse a level list the trade table cannot be made of (one line each)."""
    if not levels:
        raise UserError("fidelity: no level to run")
    if eject:
        if all(model in CANNOT_EJECT for model, _ in levels):
            raise UserError("--eject: no level given can eject (the point model has no die "
                            "wall); add column or an FEM mesh")
        if levels[-1][0] != "fem":
            raise UserError(f"--eject: the reference (the last level) is {levels[-1][0]!r}; "
                            "it must be an FEM mesh (only the FEM ejects the whole tablet)")


def fidelity_table(table, fill_density, press: Press, *, to_pressure=150e6, wall_friction=0.2,
                   levels=LEVELS, progress=None, eject=False) -> xr.Dataset:
    """Run every level and return the trade table as a Dataset on dim ``level``, the last
    level the reference; ``progress()`` is called after each level. ``eject``: every
    level that can ejects after unloading, and the table adds the ejection read-out and
    its errors (module notes)."""
    levels = tuple(levels)
    check_levels(levels, eject)
    runs = []
    for model, mesh in levels:
        ej = eject and model not in CANNOT_EJECT
        kw = dict(to_pressure=to_pressure, model=model, mesh=mesh,
                  wall_friction=wall_friction, eject=ej)
        simulate(table, fill_density, press, Scene(), **kw)  # warm-up (numba, caches)
        t0 = time.perf_counter()
        res = simulate(table, fill_density, press, Scene(), **kw)
        runs.append((model, mesh, time.perf_counter() - t0, res))
        if progress:
            progress()
    ref = runs[-1][3]
    z_hat, r_hat = ref["z_hat"].values, ref["r_hat"].values
    q_ref = q_field(ref, z_hat, r_hat)
    rows = []
    for model, _mesh, wall, res in runs:
        q = q_field(res, z_hat, r_hat)
        qmax = np.abs(q_ref).max()
        rows.append((model, res.attrs.get("mesh", ""), wall, 100 * l1_curves(res, ref),
                     100 * np.abs(q - q_ref).max() / qmax,
                     100 * np.sqrt(np.mean((q - q_ref) ** 2)) / qmax, res.attrs["status"]))
    names = [f"{m}" + (f" {mesh_name(n)}" if n else "") for m, n in levels]
    col = list(zip(*rows, strict=True))
    ds = xr.Dataset(
        {
            "model": ("level", list(col[0]), {"long_name": "model"}),
            "mesh": ("level", list(col[1]), {"long_name": "discretisation"}),
            "wall_time": ("level", np.array(col[2]), {"units": "s",
                                                      "long_name": "wall time, one core"}),
            "L1_curve": ("level", np.array(col[3]), {"units": "%", "long_name":
                                                     "L1 of the compaction curve (Eq 30) "
                                                     "against the finest FEM"}),
            "q_error": ("level", np.array(col[4]), {"units": "%", "long_name":
                                                    "max error of q after unloading / max q "
                                                    "of the finest FEM"}),
            "q_rms_error": ("level", np.array(col[5]), {"units": "%", "long_name":
                                                        "rms error of q after unloading / max "
                                                        "q of the finest FEM"}),
            "status": ("level", list(col[6]), {"long_name": "simulation status"}),
        },
        coords={"level": ("level", names, {"long_name": "fidelity level"})},
        attrs={"to_pressure": float(to_pressure), "friction": float(wall_friction)
               if press.friction is None else float(press.friction),
               "double_ended": int(press.double_ended)},
    )
    if eject:
        ds = ds.merge(_eject_columns(runs, table, names))
        ds.attrs["eject"] = 1
        ds["wall_time"].attrs["long_name"] = ("wall time, one core: load, unload and (where "
                                              "the level can) ejection")
    return ds


def mesh_name(mesh) -> str:
    """``coarse`` or ``NRxNZ`` for a mesh given as a name or a pair."""
    return mesh if isinstance(mesh, str) else "x".join(str(int(n)) for n in mesh)


def _eject_columns(runs, table, names) -> xr.Dataset:
    """The ejection read-out of each level and its error against the last level's."""
    readouts, notes, can = [], [], []
    for model, _mesh, _wall, res in runs:
        if model in CANNOT_EJECT:
            readouts.append(dict.fromkeys(RISK_VARS, np.nan))
            notes.append(CANNOT_EJECT[model])
            can.append(0)
            continue
        r = risk_readout(res, table)
        readouts.append({k: float(r[k]) for k in RISK_VARS})
        notes.append(res.attrs.get("eject_note", "") or "")
        can.append(1)
    ref = readouts[-1]
    out = {"can_eject": ("level", np.array(can, np.int8),
                         {"units": "1", "long_name": "1 where the level can eject"}),
           "eject_note": ("level", notes, {"long_name": "what the level's ejection cannot give"})}
    for k, (units, long_name) in RISK_VARS.items():
        v = np.array([ro[k] for ro in readouts])
        out[k] = ("level", v, {"units": units, "long_name": long_name})
        if EJECT_ERROR_KIND[k] == "rel":
            with np.errstate(divide="ignore", invalid="ignore"):
                err = 100 * (v - ref[k]) / abs(ref[k]) if ref[k] != 0 else np.where(
                    v == ref[k], 0.0, np.nan)
            out[f"{k}_error"] = ("level", np.asarray(err, float), {
                "units": "%", "long_name": f"error of {k} against the finest FEM, % of its "
                                           "value (NaN: the level cannot give it)"})
        else:
            out[f"{k}_error"] = ("level", v - ref[k], {
                "units": units, "long_name": f"difference of {k} from the finest FEM (NaN: "
                                             "the level cannot give it)"})
    return xr.Dataset(out, coords={"level": ("level", names)})


def format_table(ds: xr.Dataset) -> str:
    w = max([30] + [len(str(m)) + 2 for m in ds.mesh.values])  # with ejection: longer
    lines = [f"{'level':<14}{'mesh':<{w}}{'wall time':>11}{'L1 curve':>10}{'q max err':>11}"
             f"{'q rms err':>11}  status"]
    for i in range(ds.sizes["level"]):
        lines.append(f"{str(ds.level.values[i]):<14}{str(ds.mesh.values[i]):<{w}}"
                     f"{ds.wall_time.values[i]:>9.3f} s{ds.L1_curve.values[i]:>9.3f}%"
                     f"{ds.q_error.values[i]:>10.2f}%{ds.q_rms_error.values[i]:>10.2f}%  "
                     f"{ds.status.values[i]}")
    return "\n".join(lines)


def format_eject_table(ds: xr.Dataset) -> str:
    """The ejection part of a table made with ``eject=True``: per level the wall time and
    the errors against the finest FEM ("cannot" where the level cannot give a value, "no
    ref" where the reference has none: its ejection stopped before the free tablet)."""
    lines = [f"ejection, errors against {ds.level.values[-1]} (% of its value; yield f: "
             "difference of the fraction)",
             f"{'level':<14}{'wall time':>11}" + "".join(f"{t:>10}" for t, _ in EJECT_COLUMNS)
             + "  status"]
    for i in range(ds.sizes["level"]):
        row = f"{str(ds.level.values[i]):<14}{ds.wall_time.values[i]:>9.3f} s"
        if not int(ds.can_eject.values[i]):
            lines.append(row + f"  {ds.eject_note.values[i]}")
            continue
        for _, k in EJECT_COLUMNS:
            e = float(ds[f"{k}_error"].values[i])
            if not np.isfinite(float(ds[k].values[-1])):
                row += f"{'no ref':>10}"  # the reference's ejection stopped before it
            elif not np.isfinite(e):
                row += f"{'cannot':>10}"
            elif EJECT_ERROR_KIND[k] == "abs":
                row += f"{e:>10.4f}"
            else:
                row += f"{e:>9.3g}%"
        lines.append(row + f"  {ds.status.values[i]}")
    ref = {k: float(ds[k].values[-1]) for _, k in EJECT_COLUMNS}
    lines.append(
        f"reference values: peak ejection force {ref['peak_eject_force']:.1f} N, stress "
        f"{ref['peak_eject_stress'] / 1e6:.3g} MPa, residual wall stress "
        f"{ref['residual_wall_stress'] / 1e6:.3g} MPa, capping index "
        f"{ref['capping_index']:.3g}, largest shear {ref['max_shear_eject'] / 1e6:.3g} MPa, "
        f"tension {ref['max_tension_eject'] / 1e6:.3g} MPa, shear-yield fraction "
        f"{ref['shear_yield_fraction_eject']:.3g}")
    for note in dict.fromkeys(str(n) for n in ds.eject_note.values if str(n)):
        if not note.startswith("cannot eject"):
            lines.append(f"note: {note}")
    return "\n".join(lines)
