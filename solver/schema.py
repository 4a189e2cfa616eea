"""The simulation result schema: one vocabulary from ``simulate`` to the cube and the report.

Every simulator (:mod:`solver.reduced.point`, :mod:`solver.reduced.column`,
:mod:`solver.fem`) returns an ``xarray.Dataset`` built here, the virtual press writes its
data sets with the same curve names, and the campaign store and the report read them by
these names. Each name is defined once, with its units and long name:

* :data:`CURVE_VARS` on dim ``step``: the compaction curve (what a press records) and the
  stage of each step (:data:`STAGE_ATTRS`, CF flags ``load unload eject``);
* :data:`POINT_VARS`, extra per-step variables of the 0-D model;
* :data:`STATE_VARS`, per-step variables of the tablet a press does not record (the
  FEM's and the column's; the ejection diagnostics NaN outside the ejection stage);
* :data:`RISK_VARS`: the scalar risk read-out of a tablet (:mod:`solver.fem.risk`);
* :data:`FIELD_VARS` on ``(field_stage, z_hat, r_hat)``: stress and density fields at the
  end of a stage on the normalised grid ``r_hat = r / R``, ``z_hat = z / H``;
* :data:`PROFILE_VARS` on ``(stage_end, slice)``: the column's slice profiles;
* :data:`RESULT_ATTRS`: the attributes every result carries.

Sign conventions: punch and radial stresses on curves and ``p`` are compression positive;
field stress components are tension positive (as the FEM computes them); ``q`` is the
von Mises stress. ``wall_force`` is the net axial friction force between powder and die
wall: on the powder upwards, on the wall downwards, so positive while the upper punch
presses the powder down the die.

>>> import numpy as np
>>> ds = curve_dataset({"height": np.array([1e-2, 8e-3]), "rho_m": np.array([0.3, 0.375]),
...                     "sigma_top": np.array([0.0, 1e6])}, np.array([0, 0]),
...                    punch_speed=1e-4, double_ended=True, attrs={"model": "point"})
>>> float(ds.time[-1]), ds.sigma_top.attrs["units"], ds.stage.attrs["flag_meanings"]
(10.0, 'Pa', 'load unload eject')
"""

from __future__ import annotations

import numpy as np
import xarray as xr

STAGES = ("load", "unload", "eject")
STAGE_LOAD, STAGE_UNLOAD, STAGE_EJECT = 0, 1, 2
STAGE_ATTRS = {"units": "1", "long_name": "stage",
               "flag_values": np.array([STAGE_LOAD, STAGE_UNLOAD, STAGE_EJECT], np.int8),
               "flag_meanings": " ".join(STAGES)}

CURVE_VARS = {
    "time": ("s", "time since the punches first touched the powder"),
    "height": ("m", "punch gap (during ejection: the tablet's height)"),
    "rho_m": ("1", "in-die relative density: solid volume / die volume between the punches"),
    "sigma_top": ("Pa", "upper punch stress (compression positive)"),
    "sigma_bottom": ("Pa", "lower punch stress (compression positive)"),
    "sigma_r": ("Pa", "radial stress at the die-wall sensor (compression positive)"),
    "wall_force": ("N", "net axial friction force between powder and die wall (on the "
                        "powder upwards positive)"),
    "wall_force_gross": ("N", "sum of the magnitudes of the local wall friction forces"),
    "eject_travel": ("m", "lower punch travel since the start of ejection"),
    "eject_force": ("N", "ejection force: the lower punch load cell's reading while it "
                         "pushes the tablet out (compression positive)"),
}
STATE_VARS = {
    "sigma_r_mean": ("Pa", "mean radial die-wall stress over the tablet's side in the die "
                           "(compression positive)"),
    "contact_height": ("m", "height of the tablet's side still in the die"),
    "sigma_r_swept": ("Pa", "die-wall sensor's mean radial stress over the increment: the "
                            "wall pressure averaged over the side that slid past the sensor "
                            "(ejection; compression positive)"),
    "tablet_diameter": ("m", "mean diameter of the tablet's side face"),
    "max_shear": ("Pa", "largest maximum shear stress (s1 - s3) / 2 in the tablet"),
    "max_shear_r_hat": ("1", "radius / die radius where max_shear occurs"),
    "max_shear_z_hat": ("1", "height above the lower face / tablet height where max_shear "
                             "occurs"),
    "max_tension": ("Pa", "largest principal stress s1 in the tablet (tension positive)"),
    "max_tension_r_hat": ("1", "radius / die radius where max_tension occurs"),
    "max_tension_z_hat": ("1", "height above the lower face / tablet height where "
                               "max_tension occurs"),
    "shear_yield_fraction": ("1", "volume fraction of the tablet yielding on the shear "
                                  "failure line of the dDPC (shear, transition or apex)"),
}
RISK_VARS = {
    "peak_eject_force": ("N", "peak ejection force"),
    "peak_eject_stress": ("Pa", "peak ejection stress: peak ejection force / (pi D h), h the "
                                "in-die tablet height at the start of ejection"),
    "residual_wall_stress": ("Pa", "residual radial die-wall stress after unloading, mean over "
                                   "the tablet's side (compression positive)"),
    "max_shear_eject": ("Pa", "largest maximum shear stress during and after ejection"),
    "max_shear_eject_r_hat": ("1", "radius / die radius where max_shear_eject occurs"),
    "max_shear_eject_z_hat": ("1", "height above the lower face / tablet height where "
                                   "max_shear_eject occurs"),
    "max_shear_eject_travel": ("m", "lower punch travel at which max_shear_eject occurs"),
    "max_tension_eject": ("Pa", "largest principal tension during and after ejection"),
    "max_tension_eject_r_hat": ("1", "radius / die radius where max_tension_eject occurs"),
    "max_tension_eject_z_hat": ("1", "height above the lower face / tablet height where "
                                     "max_tension_eject occurs"),
    "max_tension_eject_travel": ("m", "lower punch travel at which max_tension_eject occurs"),
    "max_shear_free": ("Pa", "largest maximum shear stress in the ejected, free tablet"),
    "max_tension_free": ("Pa", "largest principal tension in the ejected, free tablet"),
    "shear_yield_fraction_eject": ("1", "largest volume fraction of the tablet yielding on "
                                        "the shear failure line during ejection"),
    "axial_recovery": ("1", "axial elastic recovery (h_free - h_min) / h_min, h_min the "
                            "smallest in-die height under load"),
    "axial_recovery_out_of_die": ("1", "out-of-die axial recovery (h_free - h_unloaded) / "
                                       "h_unloaded"),
    "radial_recovery": ("1", "radial elastic recovery (D_free - D) / D"),
    "tablet_density": ("1", "mean plastic (out-of-die) relative density of the tablet"),
    "axial_strength": ("Pa", "axial crushing strength of the card at the tablet density"),
    "tensile_strength": ("Pa", "diametral tensile strength of the card at the tablet density"),
    "capping_index": ("1", "capping index: residual_wall_stress / axial_strength (above 1: "
                           "capping expected)"),
    "tension_ratio": ("1", "max_tension_eject / tensile_strength (above 1: tensile fracture "
                           "expected)"),
}

POINT_VARS = {
    "rho": ("1", "plastic (out-of-die) relative density"),
    "p": ("Pa", "hydrostatic stress (compression positive)"),
    "q": ("Pa", "von Mises stress"),
    "point_status": ("1", "return-mapping segment or failure code (solver.material.dpc)"),
}
FIELD_VARS = {
    "sigma_rr": ("Pa", "radial stress (tension positive)"),
    "sigma_zz": ("Pa", "axial stress (tension positive)"),
    "sigma_tt": ("Pa", "hoop stress (tension positive)"),
    "sigma_rz": ("Pa", "shear stress"),
    "p": ("Pa", "hydrostatic stress (compression positive)"),
    "q": ("Pa", "von Mises stress"),
    "rho": ("1", "plastic (out-of-die) relative density"),
}
PROFILE_VARS = {
    "profile_rho": ("1", "slice plastic (out-of-die) relative density"),
    "profile_sigma_z": ("Pa", "slice axial stress (compression positive)"),
    "profile_sigma_r": ("Pa", "slice radial stress at the die wall (compression positive)"),
    "profile_z": ("m", "slice centre height above the lower punch face"),
    "profile_h": ("m", "slice height"),
}
FIELD_COORDS = {
    "r_hat": ("1", "radius / die radius"),
    "z_hat": ("1", "height above the lower punch / tablet height"),
    "field_stage": ("1", "stage at whose end the fields are taken"),
}
RESULT_ATTRS = {
    "model": "point, column or fem",
    "mesh": "the discretisation, in words",
    "die_diameter": "m",
    "fill_height": "m",
    "fill_density": "relative density of the filled die",
    "double_ended": "1 when both punches move",
    "increments": "number of steps after the first",
    "newton_iterations": "equilibrium iterations (0 for the point model)",
    "wall_time_s": "s",
    "status": "ok, or why the simulation stopped",
}


def var(name: str, dims, values, table=None) -> tuple:
    """``(dims, values, attrs)`` of a schema variable (``table`` defaults to every table
    of this module that holds ``name``)."""
    for t in (table,) if table is not None else (CURVE_VARS, POINT_VARS, FIELD_VARS,
                                                  PROFILE_VARS, STATE_VARS, RISK_VARS):
        if name in t:
            units, long_name = t[name]
            return dims, values, {"units": units, "long_name": long_name}
    raise KeyError(f"{name!r} is not in the result schema")


def stage_var(dims, values) -> tuple:
    """The ``stage`` variable: int8 codes with the CF flag attributes."""
    return dims, np.asarray(values).astype(np.int8), dict(STAGE_ATTRS)


def curve_time(height, punch_speed: float, double_ended: bool, travel=None) -> np.ndarray:
    """Time (s) of each step of a V-shaped punch motion at ``punch_speed`` (m/s) per punch:
    the accumulated change of the punch gap over the gap speed; where ``travel`` (the
    lower punch's ejection travel, NaN outside ejection) is given, its change over the
    punch speed (the lower punch ejects at the punch speed)."""
    gap_speed = punch_speed * (2 if double_ended else 1)
    dt = np.abs(np.diff(height)) / gap_speed
    if travel is not None:
        tr = np.asarray(travel, float)
        ej = np.isfinite(tr[1:])
        dt = np.where(ej, np.abs(np.diff(np.where(np.isfinite(tr), tr, 0.0))) / punch_speed,
                      dt)
    return np.concatenate([[0.0], np.cumsum(dt)])


def curve_dataset(curves: dict, stage, *, punch_speed: float, double_ended: bool,
                  attrs: dict, extra: dict | None = None) -> xr.Dataset:
    """A result Dataset on dim ``step`` from the curve arrays (names of
    :data:`CURVE_VARS`; ``time`` is computed from ``height``), the stage codes and the
    attributes; ``extra`` maps other schema names to arrays on ``step``."""
    height = np.asarray(curves["height"], float)
    travel = curves.get("eject_travel", (extra or {}).get("eject_travel"))
    data = {"time": var("time", "step", curve_time(height, punch_speed, double_ended,
                                                     travel))}
    for name in CURVE_VARS:
        if name in curves and name != "time":
            data[name] = var(name, "step", np.asarray(curves[name], float))
    data["stage"] = stage_var("step", stage)
    for name, values in (extra or {}).items():
        data[name] = var(name, "step", values)
    coords = {"step": ("step", np.arange(height.size), {"units": "1", "long_name": "step"})}
    return xr.Dataset(data, coords=coords, attrs=dict(attrs))


def field_coords(r_hat, z_hat, stages) -> dict:
    """The coordinates of the field grid."""
    def c(name, values, dtype=None):
        units, long_name = FIELD_COORDS[name]
        return name, np.asarray(values, dtype=dtype), {"units": units, "long_name": long_name}

    return {"r_hat": c("r_hat", r_hat, float), "z_hat": c("z_hat", z_hat, float),
            "field_stage": c("field_stage", list(stages), object)}


def with_fields(ds: xr.Dataset, r_hat, z_hat, fields: dict[str, dict]) -> xr.Dataset:
    """``ds`` with the fields of each stage: ``fields`` maps a stage name to a dict of
    :data:`FIELD_VARS` arrays on ``(z_hat, r_hat)``."""
    if not fields:
        return ds
    stages = list(fields)
    # one Dataset merged in, not a variable at a time (6 ms -> 1.4 ms, a tenth of a
    # coarse FE run)
    new = xr.Dataset({name: var(name, ("field_stage", "z_hat", "r_hat"),
                                np.stack([fields[s][name] for s in stages]), FIELD_VARS)
                      for name in FIELD_VARS}, coords=field_coords(r_hat, z_hat, stages))
    return xr.merge([ds, new], combine_attrs="override", join="outer", compat="equals")
