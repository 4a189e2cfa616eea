"""The press, its tooling and stages, and the Scene: what a simulation must deliver.

A :class:`Press` says what the tooling is and how it moves: die diameter, fill (a height,
or a mass with a fill density), V-shaped punch motion at a constant speed, double- or
single-ended, the die-wall sensor height, and wall friction (a coefficient, a
``(rho, mu)`` table, or ``None`` for the card's own value). A :class:`Scene` says what a
simulation must deliver: ``curves`` (punch stress and density), ``wall`` (die-wall
stresses too) or ``fields`` (stress and density fields at the end of stages), and how
accurately (``low``, ``medium``, ``high``). :func:`choose_fidelity` gives each scene the
cheapest model that delivers it; :func:`solver.simulate.simulate` runs a card at a chosen
or chosen-for-you fidelity.

Stages: loading to an in-die density, to a punch gap (converted to the density it
implies) or to a peak upper-punch pressure; unloading until the punch force is zero;
ejection (``simulate(..., eject=True)``): the upper punch withdrawn, the lower punch
pushes the tablet out of the die, whose top stands ``die_top`` above the top of the fill
(default 0: the die filled level with its top) and releases the tablet over an exit
chamfer ``die_exit`` long (:mod:`solver.fem.eject`). The ejection and what it does to the
tablet (capping, lamination: the risk read-out of :mod:`solver.fem.risk`) need the FEM,
the scene ``outputs="ejection"``; the column gives the ejection force while the tablet is
wholly in the die, the 0-D model none.

>>> choose_fidelity(Scene(outputs="curves"), Press(friction=0.0))
('point', None)
>>> choose_fidelity(Scene(outputs="fields", accuracy="low"), Press(friction=0.2))
('fem', 'coarse')
>>> choose_fidelity(Scene(outputs="ejection"), Press(friction=0.0))
('fem', 'standard')
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ParameterError
from .friction import friction_table, is_frictionless

OUTPUTS = ("curves", "wall", "fields", "ejection")
ACCURACY = ("low", "medium", "high")
MODELS = ("point", "column", "fem")
FEM_MESH_FOR_ACCURACY = {"low": "coarse", "medium": "standard", "high": "fine"}


@dataclass(frozen=True)
class Press:
    """Tooling and motion. SI units: m, m/s; ``friction`` dimensionless."""

    die_diameter: float = 11.28e-3
    fill_height: float = 10e-3
    punch_speed: float = 0.2e-3
    double_ended: bool = True
    sensor_height: float | None = None
    friction: float | tuple | None = None
    die_top: float = 0.0
    die_exit: float = 0.2e-3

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
        if self.friction is not None:
            friction_table(self.friction, "press: friction")
        for name, lo, hi in (("die_top", 0.0, 0.2), ("die_exit", 1e-6, 1e-2)):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and np.isfinite(v) and lo <= v <= hi):
                raise ParameterError(f"press: {name} = {v!r} outside [{lo}, {hi}] m")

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
        return is_frictionless(self.friction)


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

    Fields need the FEM (mesh by accuracy), and so do the ejection and its risk read-out
    (the tablet leaving the die: radial release, shear at the exit), at the standard mesh
    for low and medium accuracy (the exit's shear is a stress concentration the coarse
    mesh smears) and the fine one for high. Measured (``tabletscreen fidelity --eject``,
    MCC PH-102 at 150 MPa, double- and single-ended, docs/notes/ejection.md): against the
    fine mesh the peak ejection force, the residual wall stress and the capping index are
    within 0.3 % on the standard mesh and 0.9 % on the coarse one (and the column's
    breakaway force within 0.7 %), while the largest shear stress during ejection is
    21-27 % (standard) and 47-49 % (coarse) below the fine mesh's: it is the exit's shear
    that needs the standard mesh, and it is not mesh-converged there (a Gauss-point value
    at the exit corner). Curves
    without friction are exact in the 0-D model. Curves or wall stresses with friction
    take the column, unless high accuracy is asked, which takes the standard FEM (the
    column has no radial gradients).
    """
    if scene.outputs == "fields":
        return "fem", FEM_MESH_FOR_ACCURACY[scene.accuracy]
    if scene.outputs == "ejection":
        return "fem", "fine" if scene.accuracy == "high" else "standard"
    if press.frictionless() and scene.outputs == "curves":
        return "point", None
    if scene.accuracy == "high":
        return "fem", "standard"
    return "column", None


def check_stages(*, unload: bool, eject: bool, die_top: float = 0.0) -> None:
    """Refuse a stage sequence no model can run: ejection without unloading, or a die top
    (m, above the top of the fill) below the fill."""
    if eject and not unload:
        raise ParameterError("ejection follows unloading: eject=True needs unload=True")
    if not (np.isfinite(die_top) and die_top >= 0):
        raise ParameterError(f"die_top = {die_top!r} m: the die top cannot stand below the "
                             "top of the fill")


def check_one_target(**targets) -> str:
    """The name of the one target given (not None) among ``targets``; refused unless
    exactly one is given.

    >>> check_one_target(to_density=0.8, to_pressure=None)
    'to_density'
    """
    given = [k for k, v in targets.items() if v is not None]
    if len(given) != 1:
        raise ParameterError(f"give exactly one of {', '.join(targets)}")
    return given[0]

