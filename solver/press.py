"""The press, its tooling and stages, the Scene, and one entry point for all models.

A :class:`Press` says what the tooling is and how it moves: die diameter, fill (a height,
or a mass with a fill density), V-shaped punch motion at a constant speed, double- or
single-ended, the die-wall sensor height, and wall friction (a coefficient, a
``(rho, mu)`` table, or ``None`` for the card's own value). A :class:`Scene` says what a
simulation must deliver: ``curves`` (punch stress and density), ``wall`` (die-wall
stresses too) or ``fields`` (stress and density fields at the end of stages), and how
accurately (``low``, ``medium``, ``high``). :func:`choose_fidelity` gives each scene the
cheapest model that delivers it; :func:`simulate` runs a card at a chosen or chosen-for-you
fidelity.

Stages: loading to an in-die density, to a punch gap (converted to the density it
implies) or to a peak upper-punch pressure; unloading until the punch force is zero.
Ejection is not modelled yet (``eject=True`` is refused with a message).

>>> from solver.dpc import DPCTable
>>> t = DPCTable(rho=[0.3, 0.99], E=[1e8, 1e10], nu=[0.1, 0.3], d=[1e4, 5e7],
...              beta=[60, 65], R=[0.5, 1.0], pb=[1e6, 5e8])
>>> choose_fidelity(Scene(outputs="curves"), Press(friction=0.0))
('point', None)
>>> r = simulate(t, 0.3, Press(friction=0.0), Scene(), to_pressure=50e6)
>>> r.attrs["model"], r.attrs["status"]
('point', 'ok')
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .errors import ParameterError

OUTPUTS = ("curves", "wall", "fields")
ACCURACY = ("low", "medium", "high")
MODELS = ("point", "column", "fem")
FEM_MESH_FOR_ACCURACY = {"low": "coarse", "medium": "standard", "high": "fine"}
COLUMN_SLICES = 10


@dataclass(frozen=True)
class Press:
    """Tooling and motion. SI units: m, m/s; ``friction`` dimensionless."""

    die_diameter: float = 11.28e-3
    fill_height: float = 10e-3
    punch_speed: float = 0.2e-3
    double_ended: bool = True
    sensor_height: float | None = None
    friction: float | tuple | None = None

    def __post_init__(self):
        for name, lo, hi in (("die_diameter", 1e-3, 0.1), ("fill_height", 1e-4, 0.2),
                             ("punch_speed", 1e-7, 10.0)):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and np.isfinite(v) and lo <= v <= hi):
                raise ParameterError(f"press: {name} = {v!r} outside [{lo}, {hi}] (SI units)")
        if self.sensor_height is not None and not 0 <= self.sensor_height <= self.fill_height:
            raise ParameterError(
                f"press: sensor_height = {self.sensor_height!r} m is not within the fill "
                f"(0 to {self.fill_height} m)")
        f = self.friction
        if f is not None and not isinstance(f, tuple):
            if not (np.isfinite(f) and 0 <= f <= 2):
                raise ParameterError(f"press: friction = {f!r} outside [0, 2]")

    @classmethod
    def from_fill_mass(cls, mass, true_density, fill_density, **kw) -> Press:
        """A press whose fill height holds ``mass`` (kg) at ``fill_density``."""
        d = kw.get("die_diameter", cls.die_diameter)
        height = mass / (true_density * fill_density * np.pi * d**2 / 4)
        return cls(fill_height=float(height), **kw)

    def gap_to_density(self, gap, fill_density):
        """In-die relative density at punch gap ``gap`` (m)."""
        return fill_density * self.fill_height / gap

    def frictionless(self):
        f = self.friction
        return f is not None and not isinstance(f, tuple) and f == 0


@dataclass(frozen=True)
class Scene:
    """What a simulation must deliver and how accurately."""

    outputs: str = "curves"
    accuracy: str = "medium"
    field_stages: tuple = field(default=("load", "unload"))

    def __post_init__(self):
        if self.outputs not in OUTPUTS:
            raise ParameterError(f"scene: outputs = {self.outputs!r}, expected one of {OUTPUTS}")
        if self.accuracy not in ACCURACY:
            raise ParameterError(
                f"scene: accuracy = {self.accuracy!r}, expected one of {ACCURACY}")


def choose_fidelity(scene: Scene, press: Press) -> tuple[str, str | None]:
    """The cheapest model (and FEM mesh) that delivers ``scene`` for ``press``.

    Fields need the FEM (mesh by accuracy). Curves without friction are exact in the
    0-D model. Curves or wall stresses with friction take the column, unless high
    accuracy is asked, which takes the standard FEM (the column has no radial
    gradients).
    """
    if scene.outputs == "fields":
        return "fem", FEM_MESH_FOR_ACCURACY[scene.accuracy]
    if press.frictionless() and scene.outputs == "curves":
        return "point", None
    if scene.accuracy == "high":
        return "fem", "standard"
    return "column", None


def simulate(tables, fill_density, press: Press = Press(), scene: Scene = Scene(), *,
             to_density=None, to_pressure=None, to_gap=None, model=None, mesh=None,
             card=None, unload=True, eject=False, increments=None, max_wall_time=300.0,
             wall_friction=0.0):
    """Simulate die compaction of a card (or per-element cards) on ``press``.

    ``tables``: a DPCTable, or a list with ``card`` giving each FE element's table (FEM
    only). One target: ``to_density`` (in-die relative density), ``to_gap`` (m) or
    ``to_pressure`` (Pa); the FEM also takes a list of densities or pressures, served by
    one loading. ``model``/``mesh`` default to :func:`choose_fidelity`. ``wall_friction``
    is used when ``press.friction`` is None (the card's value). Returns a result Dataset
    (DESIGN.md 4.3) or, for a list of targets, a list of them.
    """
    from . import axisym, column, point
    from .dpc import DPCTable

    if eject:
        raise ParameterError("ejection is not modelled yet; simulate load and unload only")
    if sum(v is not None for v in (to_density, to_pressure, to_gap)) != 1:
        raise ParameterError("give exactly one of to_density, to_pressure, to_gap")
    if to_gap is not None:
        to_density = np.asarray(press.gap_to_density(np.asarray(to_gap, float),
                                                     float(np.mean(fill_density))))
        if to_density.ndim == 0:
            to_density = float(to_density)
    if model is None:
        model, auto_mesh = choose_fidelity(scene, press)
        mesh = mesh or auto_mesh
    if model not in MODELS:
        raise ParameterError(f"model {model!r}: expected one of {MODELS}")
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
                             unload=unload, increments=increments, wall_friction=wall_friction,
                             **{key: float(v)}) for v in targets]
    common = dict(to_density=to_density, to_pressure=to_pressure, unload=unload,
                  fill_height=press.fill_height, die_diameter=press.die_diameter,
                  punch_speed=press.punch_speed, double_ended=press.double_ended)
    if model == "point":
        # the 0-D die is frictionless by definition; the result says when friction was asked
        res = point.compact(tables, float(fill_density), increments=increments or 200, **common)
        res.attrs["friction_ignored"] = int(friction not in (0, 0.0, None))
        return res
    if model == "column":
        # 10 slices and 100 increments: the column's own error against the fine FEM
        # (0.17 % L1) dominates its discretisation error from there on
        return column.compact_column(tables, float(fill_density), friction=friction,
                                     increments=increments or 100, n_slices=COLUMN_SLICES,
                                     sensor_height=press.sensor_height, **common)
    return axisym.compact_fem(tables, fill_density, card=card, friction=friction,
                              mesh=mesh or "standard", increments=increments or 100,
                              sensor_height=press.sensor_height, max_wall_time=max_wall_time,
                              **common)


def with_friction(press: Press, friction) -> Press:
    """A copy of ``press`` with another wall friction."""
    return replace(press, friction=friction)
