"""One entry point for every model: simulate a card on a press, for a scene.

:func:`simulate` runs the 0-D point (:mod:`solver.reduced.point`), the 1-D column
(:mod:`solver.reduced.column`) or the axisymmetric FEM (:mod:`solver.fem`), chosen by
:func:`solver.die.press.choose_fidelity` unless the caller names one, and returns results
in the schema of :mod:`solver.schema`.

>>> from solver.material.dpc import DPCTable
>>> from solver.die.press import Press, Scene
>>> t = DPCTable(rho=[0.3, 0.99], E=[1e8, 1e10], nu=[0.1, 0.3], d=[1e4, 5e7],
...              beta=[60, 65], R=[0.5, 1.0], pb=[1e6, 5e8])
>>> r = simulate(t, 0.3, Press(friction=0.0), Scene(), to_pressure=50e6)
>>> r.attrs["model"], r.attrs["status"]
('point', 'ok')
"""

from __future__ import annotations

import numpy as np

from .die.friction import is_frictionless
from .die.press import MODELS, Press, Scene, check_one_target, check_stages, choose_fidelity
from .errors import ParameterError
from .fem.compact import compact_fem
from .material.dpc import DPCTable
from .reduced.column import compact_column
from .reduced.point import compact

COLUMN_SLICES = 10
DEFAULT_PRESS = Press()
DEFAULT_SCENE = Scene()


def simulate(tables, fill_density, press: Press = DEFAULT_PRESS,
             scene: Scene = DEFAULT_SCENE, *,
             to_density=None, to_pressure=None, to_gap=None, model=None, mesh=None,
             card=None, unload=True, eject=False, increments=None, max_wall_time=300.0,
             wall_friction=0.0, eject_increments=None):
    """Simulate die compaction of a card (or per-element cards) on ``press``.

    ``tables``: a DPCTable, or a list with ``card`` giving each FE element's table (FEM
    only). One target: ``to_density`` (in-die relative density), ``to_gap`` (m) or
    ``to_pressure`` (Pa); the FEM also takes a list of densities or pressures, served by
    one loading. ``model``/``mesh`` default to :func:`choose_fidelity`. ``wall_friction``
    is used when ``press.friction`` is None (the card's value). ``eject``: push the
    tablet out of the die after unloading (``press.die_top``, ``press.die_exit``): the
    FEM ejects it whole; the column only while it is wholly in the die (its upper face
    reaching the die top ends it); chosen automatically, a scene whose cheapest model is
    the 0-D one takes the column (the 0-D die has no wall); ``Scene(outputs="ejection")``
    takes the FEM and implies ``eject=True``. ``eject_increments``: the column's equal
    ejection increments (default 10; the FEM chooses its own). Returns a result Dataset
    (:mod:`solver.schema`) or, for a list of targets, a list of them.
    """
    eject = bool(eject) or scene.outputs == "ejection"  # the scene asks for the ejection
    check_stages(unload=unload, eject=eject)
    check_one_target(to_density=to_density, to_pressure=to_pressure, to_gap=to_gap)
    if to_gap is not None:
        to_density = np.asarray(press.gap_to_density(np.asarray(to_gap, float),
                                                     float(np.mean(fill_density))))
        if to_density.ndim == 0:
            to_density = float(to_density)
    if model is None:
        model, auto_mesh = choose_fidelity(scene, press)
        mesh = mesh or auto_mesh
        if eject and model == "point":
            model = "column"
    if model not in MODELS:
        raise ParameterError(f"model {model!r}: expected one of {MODELS}")
    if eject and model == "point":
        raise ParameterError("the 0-D model has no die wall to eject from: use the column "
                             "(the ejection force while the tablet is in the die) or the FEM")
    friction = press.friction if press.friction is not None else float(wall_friction)
    multi = np.ndim(to_density if to_density is not None else to_pressure) > 0
    if model != "fem":
        if not isinstance(tables, DPCTable) or card is not None or np.ndim(fill_density):
            raise ParameterError(f"the {model} model takes one card; per-element cards "
                                 "need --model fem")
        if multi:
            targets = to_density if to_density is not None else to_pressure
            key = "to_density" if to_density is not None else "to_pressure"
            return [simulate(tables, fill_density, press, scene, model=model, mesh=mesh,
                             unload=unload, eject=eject, increments=increments,
                             wall_friction=wall_friction, eject_increments=eject_increments,
                             **{key: float(v)}) for v in targets]
    common = dict(to_density=to_density, to_pressure=to_pressure, unload=unload,
                  fill_height=press.fill_height, die_diameter=press.die_diameter,
                  punch_speed=press.punch_speed, double_ended=press.double_ended)
    if model == "point":
        # the 0-D die is frictionless by definition; the result says when friction was asked
        res = compact(tables, float(fill_density), increments=increments or 200, **common)
        res.attrs["friction_ignored"] = int(not (friction is None or is_frictionless(friction)))
        return res
    if model == "column":
        # 10 slices and 100 increments: the column's own error against the fine FEM
        # (0.17 % L1) dominates its discretisation error from there on
        return compact_column(tables, float(fill_density), friction=friction,
                              increments=increments or 100, n_slices=COLUMN_SLICES,
                              sensor_height=press.sensor_height, eject=eject,
                              die_top=press.die_top, **common,
                              **({} if eject_increments is None
                                 else {"eject_increments": int(eject_increments)}))
    return compact_fem(tables, fill_density, card=card, friction=friction,
                       mesh=mesh or "standard", increments=increments or 100,
                       sensor_height=press.sensor_height, max_wall_time=max_wall_time,
                       eject=eject, die_top=press.die_top, release_length=press.die_exit,
                       **common)
