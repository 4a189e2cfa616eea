"""Simulate one card from the command line: read, run the chosen model, write."""

from __future__ import annotations

import json

import xarray as xr

from solver import point

from .errors import UserError
from .formulation import card_table, read_card
from .ncio import stamp, write_atomic


def simulate_card(card_path, *, model="point", mesh="standard", press_file=None, friction=None,
                  single_ended=False, to_density=None, to_pressure=None, unload=True,
                  eject=False, increments=200, output=None) -> xr.Dataset:
    """Run one simulation of the card at ``card_path`` and write it to ``output``.

    ``to_pressure`` is in Pa. Only the 0-D ``point`` model exists so far; the column
    and FEM models are reported as not yet available rather than silently replaced.
    """
    card = read_card(card_path)
    table = card_table(card, str(card_path))
    rho0 = float(card.attrs["fill_density"])
    if model != "point":
        raise UserError(f"--model {model}: not yet available in this version (use point)")
    if press_file is not None or friction not in (None, 0.0) or eject:
        raise UserError("the point model is a frictionless die: --press, --friction and "
                        "--eject need --model column or fem")
    if to_density is not None and not (rho0 < to_density < 1):
        raise UserError(f"--to-density {to_density}: must lie between the card's fill "
                        f"density {rho0} and 1")
    res = point.compact(table, rho0, to_density=to_density, to_pressure=to_pressure,
                        unload=unload, increments=increments,
                        double_ended=not single_ended)
    res.attrs["card"] = str(card_path)
    provenance = {"card": str(card_path), "model": model, "increments": increments,
                  "target": {"to_density": to_density, "to_pressure_Pa": to_pressure},
                  "unload": unload, "composition": json.loads(card.attrs["composition"])}
    if output is not None:
        write_atomic(stamp(res, "tabletscreen simulation result", provenance), output)
    return res
