"""Per-task result files, the run directory, resume, and the result cube.

A run directory holds::

    RUN_DIR/manifest.json     the plan: samples, routes, task ids (written before any task)
    RUN_DIR/campaign.toml     a copy of the campaign file
    RUN_DIR/tasks/<id>.nc     one finished task (one composition, every level), atomic
    RUN_DIR/failed/<id>.json  the reason a task failed in the last run (re-run on resume)
    RUN_DIR/cube.nc           the result cube (``collect``)
    RUN_DIR/.lock             a file lock: one run per directory
    RUN_DIR/.run-token        the running run's token: its workers may write tasks/

A task id is a content hash of the route and its input cards' bytes, the press, the
scene (model, mesh, increments, budget), the levels and the package version, so an
unchanged task is never recomputed and a changed one never reuses a stale file. A task
file counts as finished only if it opens, carries ``complete = 1`` and its own id: a
temporary file of :func:`~screening.ncio.write_atomic` (``.name.tmp``), a truncated or
otherwise corrupt file is neither skipped on resume nor collected.

The cube (DESIGN.md 4.4): dims ``sample``, ``component``, ``level`` (the target in-die
density or punch pressure), ``t_hat`` (the curve axis) and ``field_stage``, ``z_hat``,
``r_hat`` (the field grid, FEM only). Each curve is resampled on ``t_hat`` = time / end
time of that simulation (0 = first contact, 1 = end of unloading, ``N_CURVE`` points,
linear interpolation; ``stage`` takes the stage of the last step at or before). Summary
variables on (sample, level): ``peak_pressure`` (the upper-punch stress at the end of
loading, i.e. the pressure to reach a target density), ``peak_rho_m``,
``residual_sigma_r`` (radial stress at the die-wall sensor after unloading),
``peak_q_unload`` (largest von Mises stress after unloading on the field grid),
``rho_out`` (out-of-die relative density: volume mean of the FEM density field, the
column's slice densities, or the 0-D value) and ``tensile_strength``
``d / (sqrt(13) - (2/3) tan beta)`` with the card's ``d`` and ``beta`` at ``rho_out``
(diametral test on the shear line, DESIGN.md 5).
"""

from __future__ import annotations

import json
import math
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import xarray as xr
from filelock import FileLock, Timeout

from .errors import UserError
from .ncio import stamp, write_atomic

N_CURVE = 101
CURVE_VARS = {
    "time": ("s", "time"),
    "height": ("m", "punch gap"),
    "rho_m": ("1", "in-die relative density"),
    "sigma_top": ("Pa", "upper punch stress (compression positive)"),
    "sigma_bottom": ("Pa", "lower punch stress (compression positive)"),
    "sigma_r": ("Pa", "radial stress at the die-wall sensor (compression positive)"),
    "wall_force": ("N", "die-wall friction force"),
}
FIELD_VARS = {
    "sigma_rr": ("Pa", "radial stress"), "sigma_zz": ("Pa", "axial stress"),
    "sigma_tt": ("Pa", "hoop stress"), "sigma_rz": ("Pa", "shear stress"),
    "p": ("Pa", "hydrostatic stress (compression positive)"),
    "q": ("Pa", "von Mises stress"), "rho": ("1", "relative density"),
}
SUMMARY_VARS = {
    "peak_pressure": ("Pa", "upper punch stress at the end of loading"),
    "peak_rho_m": ("1", "in-die relative density at the end of loading"),
    "residual_sigma_r": ("Pa", "residual radial stress at the die wall after unloading"),
    "peak_q_unload": ("Pa", "peak von Mises stress after unloading"),
    "rho_out": ("1", "out-of-die relative density"),
    "tensile_strength": ("Pa", "predicted diametral tensile strength at rho_out"),
    "sim_wall_time": ("s", "simulation wall time"),
}
STAGE_ATTRS = {"units": "1", "long_name": "stage", "flag_values": np.array([0, 1, 2], np.int8),
               "flag_meanings": "load unload eject"}


# ----------------------------------------------------------------------------------
# one task's result
# ----------------------------------------------------------------------------------


def _resample(res: xr.Dataset) -> dict:
    t = res["time"].values.astype(float)
    keep = np.concatenate([[True], np.diff(t) > 0])
    t_end = t[keep][-1] if t[keep][-1] > 0 else 1.0
    grid = np.linspace(0.0, 1.0, N_CURVE) * t_end
    out = {}
    for k in CURVE_VARS:
        if k in res:
            out[k] = np.interp(grid, t[keep], res[k].values.astype(float)[keep])
        else:
            out[k] = np.full(N_CURVE, np.nan)
    idx = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, t.size - 1)
    out["stage"] = res["stage"].values[idx].astype(np.int8)
    return out


def tensile_strength(card: xr.Dataset, rho) -> float:
    """sigma_t = d / (sqrt(13) - (2/3) tan beta) with d, beta of ``card`` at ``rho`` (Pa)."""
    if not np.isfinite(rho):
        return math.nan
    d = float(np.interp(rho, card["rho"].values, card["d"].values))
    tb = math.tan(math.radians(float(np.interp(rho, card["rho"].values, card["beta"].values))))
    den = math.sqrt(13) - 2.0 / 3.0 * tb
    return d / den if den > 0 else math.nan


def _summary(res: xr.Dataset, card: xr.Dataset, unload: bool, grid) -> dict:
    from .fidelity import _q_field

    stage = res["stage"].values
    load = stage == 0
    s = {"peak_pressure": float(res["sigma_top"].values[load].max()) if load.any() else np.nan,
         "peak_rho_m": float(res["rho_m"].values[load].max()) if load.any() else np.nan,
         "residual_sigma_r": float(res["sigma_r"].values[-1]) if unload else np.nan,
         "sim_wall_time": float(res.attrs.get("wall_time_s", np.nan))}
    q = np.nan
    rho_out = np.nan
    if unload:
        model = res.attrs.get("model")
        try:
            q = float(np.nanmax(_q_field(res, grid, grid)))
        except (KeyError, ValueError, IndexError):
            q = np.nan
        if model == "fem" and "rho" in res:
            w = np.broadcast_to(res["r_hat"].values[None, :], res["rho"].shape[1:])
            rho_out = float(np.sum(res["rho"].sel(field_stage="unload").values * w) / w.sum())
        elif model == "column" and "profile_rho" in res:
            prof = res.sel(stage_end="unload")
            h = prof["profile_h"].values
            rho_out = float(np.sum(prof["profile_rho"].values * h) / h.sum())
        elif "rho" in res and res["rho"].dims == ("step",):
            rho_out = float(res["rho"].values[-1])
    if not np.isfinite(rho_out) and "sigma" in card.coords and np.isfinite(s["peak_pressure"]):
        rho_out = float(np.interp(s["peak_pressure"], card["sigma"].values,
                                  card["rho_out"].values))
    s["peak_q_unload"] = q
    s["rho_out"] = rho_out
    s["tensile_strength"] = tensile_strength(card, rho_out)
    return s


def task_dataset(task: dict, card: xr.Dataset | None, results: list | None,
                 status: str, wall_time: float) -> xr.Dataset:
    """One task's file: curves, fields and summaries of every level of one sample."""
    levels = np.asarray(task["levels"], float)
    L = levels.size
    grid = np.linspace(0.0, 1.0, 21)
    data = {k: np.full((L, N_CURVE), np.nan) for k in CURVE_VARS}
    data["stage"] = np.full((L, N_CURVE), -1, np.int8)
    summ = {k: np.full(L, np.nan) for k in SUMMARY_VARS}
    lstatus = [status if results is None else "" for _ in range(L)]
    fields = None
    for i, res in enumerate(results or []):
        lstatus[i] = str(res.attrs.get("status", "unknown"))
        for k, v in _resample(res).items():
            data[k][i] = v
        for k, v in _summary(res, card, task["unload"], grid).items():
            summ[k][i] = v
        if res.attrs.get("model") == "fem" and "q" in res:
            if fields is None:
                fields = {k: np.full((L, 2, grid.size, grid.size), np.nan) for k in FIELD_VARS}
            same = (np.array_equal(res["z_hat"].values, grid)
                    and np.array_equal(res["r_hat"].values, grid))
            f = res if same else res.interp(z_hat=grid, r_hat=grid)  # the FEM's grid is ours
            for k in FIELD_VARS:
                if k in f:
                    for j, st in enumerate(("load", "unload")):
                        if st in f["field_stage"].values:
                            fields[k][i, j] = f[k].sel(field_stage=st).values
    dv = {k: (("level", "t_hat"), data[k], {"units": u, "long_name": n})
          for k, (u, n) in CURVE_VARS.items()}
    dv["stage"] = (("level", "t_hat"), data["stage"], dict(STAGE_ATTRS))
    for k, (u, n) in SUMMARY_VARS.items():
        dv[k] = ("level", summ[k], {"units": u, "long_name": n})
    dv["level_status"] = ("level", np.array(lstatus, dtype=object),
                          {"units": "1", "long_name": "simulation status (ok or the reason)"})
    coords = {"level": ("level", levels, level_attrs(task["level_kind"])),
              "t_hat": ("t_hat", np.linspace(0, 1, N_CURVE),
                        {"units": "1", "long_name": "time / end time of the simulation"})}
    if fields is not None:
        for k, (u, n) in FIELD_VARS.items():
            dv[k] = (("level", "field_stage", "z_hat", "r_hat"), fields[k],
                     {"units": u, "long_name": n})
        coords.update(field_grid_coords(grid))
    ok = results is not None and all(s == "ok" for s in lstatus)
    overall = "ok" if ok else status if results is None else "failed: " + "; ".join(
        f"level {lv:g}: {s}" for lv, s in zip(levels, lstatus, strict=True) if s != "ok")
    attrs = {"task_id": task["id"], "sample_id": task["sample_id"], "sample": task["sample"],
             "composition": json.dumps(task["composition"]), "route": task["route"]["method"],
             "route_json": json.dumps(task["route"], sort_keys=True), "status": overall,
             "model": task["model"], "mesh": task["mesh"] or "", "task_wall_time_s": wall_time,
             "complete": 1}
    if card is not None:
        for a in ("true_density", "fill_density", "wall_friction"):
            attrs[f"card_{a}"] = float(card.attrs[a])
    return xr.Dataset(dv, coords=coords, attrs=attrs)


def level_attrs(kind: str) -> dict:
    if kind == "to_density":
        return {"units": "1", "long_name": "target in-die relative density"}
    return {"units": "Pa", "long_name": "target peak punch pressure"}


def field_grid_coords(grid) -> dict:
    return {"field_stage": ("field_stage", np.array(["load", "unload"], dtype=object),
                            {"units": "1", "long_name": "end of stage of the field"}),
            "z_hat": ("z_hat", grid, {"units": "1", "long_name": "height / tablet height"}),
            "r_hat": ("r_hat", grid, {"units": "1", "long_name": "radius / die radius"})}


# ----------------------------------------------------------------------------------
# the run directory
# ----------------------------------------------------------------------------------


def _finished(attrs: dict, task_id: str) -> bool:
    """A task file counts only when it says it is complete and is the task it is named
    after (a partial or foreign file is never collected)."""
    return attrs.get("complete") == 1 and attrs.get("task_id") == task_id


class RunStore:
    """The files of one run directory (see the module docstring)."""

    def __init__(self, run_dir):
        self.root = Path(run_dir)
        self.tasks = self.root / "tasks"
        self.failed = self.root / "failed"
        self.manifest_path = self.root / "manifest.json"
        self.cube_path = self.root / "cube.nc"

    @contextmanager
    def locked(self):
        """Hold the directory's lock; a second run on the same directory is a UserError."""
        self.root.mkdir(parents=True, exist_ok=True)
        lock = FileLock(str(self.root / ".lock"))
        try:
            lock.acquire(timeout=0)
        except Timeout:
            raise UserError(f"{self.root}: another run is using this directory "
                            "(lock file .lock is held)") from None
        try:
            yield self
        finally:
            lock.release()

    # -- who may write task files -------------------------------------------------
    # The workers of a local cluster write their task files themselves (the driver then
    # receives a few numbers instead of a Dataset, and does no netCDF work). A worker
    # writes only if it reads, in RUN_DIR/.run-token, the token of the run it works for:
    # that proves it sees this directory (a remote worker on another file system does
    # not, and returns its Dataset to the driver instead), and that the run is still the
    # one holding the lock (a worker left over from a killed run finds a new run's token,
    # or none, and writes nothing). A task file is a content-addressed atomic replace,
    # so the rare write racing a token change only replaces a file by an equal one.

    @property
    def token_path(self) -> Path:
        return self.root / ".run-token"

    def claim(self) -> str:
        """Write a new run token (call it holding :meth:`locked`); return it."""
        import uuid

        token = uuid.uuid4().hex
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = self.root / f".run-token.{token}.tmp"
        tmp.write_text(token)
        tmp.replace(self.token_path)
        return token

    def release(self, token: str) -> None:
        """Remove the run token if it is still ``token``: workers stop writing."""
        if self.holds(token):
            self.token_path.unlink(missing_ok=True)

    def holds(self, token: str | None) -> bool:
        """True when RUN_DIR/.run-token carries ``token``."""
        if not token:
            return False
        try:
            return self.token_path.read_text() == token
        except OSError:
            return False

    def task_path(self, task_id: str) -> Path:
        return self.tasks / f"{task_id}.nc"

    def read_task(self, task_id: str) -> xr.Dataset | None:
        """A finished task's Dataset, or None when the file is missing, partial or corrupt."""
        path = self.task_path(task_id)
        if not path.is_file():
            return None
        try:
            with xr.open_dataset(path, engine="netcdf4") as ds:
                ds = ds.load()
        except Exception:  # noqa: BLE001 - any unreadable file is "not finished"
            return None
        return ds if _finished(ds.attrs, task_id) else None

    def _read_arrays(self, task_id: str) -> tuple[dict, dict] | None:
        """(attributes, variables as numpy arrays) of a finished task file, or None as
        for :meth:`read_task`. netCDF4 directly: 10 ms a file against xarray's 25 ms, and
        :meth:`collect` (and the resume check) reads every file, serially, in the
        driver. The task files have no packing, so the raw values are the decoded ones
        (floats carry NaN as their fill value)."""
        import netCDF4
        from xarray.backends.locks import HDF5_LOCK, NETCDFC_LOCK

        path = self.task_path(task_id)
        if not path.is_file():
            return None
        try:
            # xarray's own locks, in its order: netCDF-C and HDF5 are not thread-safe
            with NETCDFC_LOCK, HDF5_LOCK, netCDF4.Dataset(path) as nc:
                attrs = {k: nc.getncattr(k) for k in nc.ncattrs()}
                if not _finished(attrs, task_id):
                    return None
                nc.set_auto_maskandscale(False)
                data = {k: np.asarray(v[...]) for k, v in nc.variables.items()}
        except Exception:  # noqa: BLE001 - any unreadable file is "not finished"
            return None
        return attrs, data

    def is_done(self, task_id: str) -> bool:
        return self._read_arrays(task_id) is not None

    def write_task(self, task: dict, ds: xr.Dataset) -> Path:
        path = write_atomic(stamp(ds, "tabletscreen campaign task result",
                                  {"task": task_provenance(task)}), self.task_path(task["id"]))
        (self.failed / f"{task['id']}.json").unlink(missing_ok=True)
        return path

    def write_failure(self, task: dict, reason: str) -> None:
        self.failed.mkdir(parents=True, exist_ok=True)
        tmp = self.failed / f".{task['id']}.json.tmp"
        tmp.write_text(json.dumps({"id": task["id"], "sample": task["sample"],
                                   "reason": reason}))
        tmp.replace(self.failed / f"{task['id']}.json")

    def failures(self) -> dict[str, str]:
        out = {}
        for p in sorted(self.failed.glob("*.json")) if self.failed.is_dir() else []:
            try:
                d = json.loads(p.read_text())
                out[d["id"]] = d["reason"]
            except (OSError, ValueError, KeyError):
                continue
        return out

    def write_manifest(self, manifest: dict) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = self.root / ".manifest.json.tmp"
        tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True))
        tmp.replace(self.manifest_path)

    def manifest(self) -> dict:
        if not self.manifest_path.is_file():
            raise UserError(f"{self.root}: not a run directory (no manifest.json)")
        try:
            return json.loads(self.manifest_path.read_text())
        except ValueError as exc:
            raise UserError(f"{self.manifest_path}: not readable JSON ({exc})") from None

    def status(self) -> dict:
        """Counts of samples by state: ok, failed (simulation or route), pending, no route."""
        m = self.manifest()
        fails = self.failures()
        counts = {"ok": 0, "failed": 0, "pending": 0, "no route": 0, "samples": 0}
        rows = []
        for s in m["samples"]:
            counts["samples"] += 1
            if s["task"] is None:
                state, why = "no route", s["reason"]
            else:
                got = self._read_arrays(s["task"])
                if got is None:
                    state, why = ("failed", fails[s["task"]]) if s["task"] in fails \
                        else ("pending", "")
                else:
                    st = str(got[0]["status"])
                    state = "ok" if st == "ok" else "failed"
                    why = "" if state == "ok" else st
            counts[state] += 1
            rows.append((s["index"], s["label"], s["route"], state, why))
        return {"counts": counts, "rows": rows}

    # ------------------------------------------------------------------------------
    def collect(self) -> xr.Dataset:
        """Build and write ``RUN_DIR/cube.nc`` from the finished task files."""
        m = self.manifest()
        comps = m["components"]
        levels = np.asarray(m["levels"], float)
        n = len(m["samples"])
        fails = self.failures()
        tasks = [self._read_arrays(s["task"]) if s["task"] else None for s in m["samples"]]
        has_fields = any(t is not None and "q" in t[1] for t in tasks)
        grid = np.linspace(0.0, 1.0, 21)
        L = levels.size
        cv = {k: np.full((n, L, N_CURVE), np.nan) for k in CURVE_VARS}
        stage = np.full((n, L, N_CURVE), -1, np.int8)
        sv = {k: np.full((n, L), np.nan) for k in SUMMARY_VARS}
        fv = {k: np.full((n, L, 2, 21, 21), np.nan) for k in FIELD_VARS} if has_fields else {}
        lstat = np.full((n, L), "", dtype=object)
        status = np.empty(n, dtype=object)
        route = np.empty(n, dtype=object)
        route_detail = np.empty(n, dtype=object)
        score = np.full(n, np.nan)
        for i, (s, t) in enumerate(zip(m["samples"], tasks, strict=True)):
            route[i] = s["route"] or "none"
            route_detail[i] = s["route_description"] or s["reason"]
            if s.get("route_score") is not None:
                score[i] = s["route_score"]
            if t is None:
                status[i] = ("no route: " + s["reason"]) if s["task"] is None else (
                    "failed: " + fails[s["task"]] if s["task"] in fails else "pending")
                lstat[i] = status[i]
                continue
            attrs, t = t
            status[i] = str(attrs["status"])
            for k in CURVE_VARS:
                cv[k][i] = t[k]
            stage[i] = t["stage"]
            for k in SUMMARY_VARS:
                sv[k][i] = t[k]
            lstat[i] = t["level_status"].astype(object)
            for k in fv:
                if k in t:
                    fv[k][i] = t[k]
        comp = np.array([s["point"] for s in m["samples"]], float).reshape(n, len(comps))
        dv = {
            "composition": (("sample", "component"), comp,
                            {"units": "1", "long_name": "weight fraction"}),
            "status": ("sample", status, {"units": "1", "long_name":
                                          "sample status (ok, failed: ..., pending, no route)"}),
            "route": ("sample", route, {"units": "1", "long_name": "prediction route"}),
            "route_detail": ("sample", route_detail,
                             {"units": "1", "long_name": "route inputs and weights"}),
            "extrapolation_distance": ("sample", score, {
                "units": "1", "long_name": "route distance: the largest distance from the "
                "target to an input, extrapolation penalised (screening.routes)"}),
            "level_status": (("sample", "level"), lstat,
                             {"units": "1", "long_name": "simulation status per level"}),
        }
        for k, (u, nm) in CURVE_VARS.items():
            dv[k] = (("sample", "level", "t_hat"), cv[k], {"units": u, "long_name": nm})
        dv["stage"] = (("sample", "level", "t_hat"), stage, dict(STAGE_ATTRS))
        for k, (u, nm) in SUMMARY_VARS.items():
            dv[k] = (("sample", "level"), sv[k], {"units": u, "long_name": nm})
        for k, (u, nm) in FIELD_VARS.items():
            if k in fv:
                dv[k] = (("sample", "level", "field_stage", "z_hat", "r_hat"), fv[k],
                         {"units": u, "long_name": nm})
        coords = {
            "sample": ("sample", np.arange(n), {"units": "1", "long_name": "sample index"}),
            "sample_id": ("sample", np.array([s["id"] for s in m["samples"]], dtype=object),
                          {"units": "1", "long_name": "composition id (hash)"}),
            "label": ("sample", np.array([s["label"] for s in m["samples"]], dtype=object),
                      {"units": "1", "long_name": "composition (weight fractions)"}),
            "component": ("component", np.array(comps, dtype=object),
                          {"units": "1", "long_name": "component"}),
            "level": ("level", levels, level_attrs(m["level_kind"])),
            "t_hat": ("t_hat", np.linspace(0, 1, N_CURVE),
                      {"units": "1", "long_name": "time / end time of the simulation"}),
        }
        if has_fields:
            coords.update(field_grid_coords(grid))
        cube = xr.Dataset(dv, coords=coords, attrs={
            "campaign": m["name"], "model": m["model"], "mesh": m["mesh"] or "",
            "samples_ok": int(sum(x == "ok" for x in status))})
        prov = {"campaign": m["name"], "campaign_sha256": m["campaign_sha256"],
                "library": m["library"], "press": m["press"], "scene": m["scene"],
                "tasks": [s["task"] for s in m["samples"]]}
        cube = stamp(cube, f"tabletscreen campaign result cube: {m['name']}", prov)
        write_atomic(cube, self.cube_path)
        return cube


def task_provenance(task: dict) -> dict:
    return {k: task[k] for k in ("id", "sample_id", "composition", "route", "press", "model",
                                 "mesh", "levels", "level_kind", "unload", "inputs_sha256",
                                 "version")}
