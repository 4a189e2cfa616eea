"""``tabletscreen simulate`` and ``tabletscreen fidelity``: one card on a press."""

from __future__ import annotations

import sys

import click

from screening.cli.errors import refuse_overwrite
from screening.cli.errors import user_errors as _user_errors
from screening.cli.options import BUDGET, DENSITY, FRICTION, INCREMENTS, MPA_PRESSURE
from screening.errors import UserError

MPA = 1e6


@click.command()
@click.argument("card", type=click.Path(dir_okay=False))
@click.option("--model", type=click.Choice(["point", "column", "fem"]), default="point",
              show_default=True, help="Fidelity level.")
@click.option("--mesh", default="standard", show_default=True,
              help="FEM mesh: coarse, standard, fine or NRxNZ.")
@click.option("--press", "press_file", type=click.Path(dir_okay=False), default=None,
              help="Press and tooling description (TOML).")
@click.option("--friction", type=FRICTION, default=None,
              help="Die-wall friction coefficient, 0..2.")
@click.option("--single-ended", is_flag=True, help="Only the upper punch moves.")
@click.option("--to-density", type=DENSITY, default=None,
              help="Target in-die relative density (above the card's fill density).")
@click.option("--to-pressure", type=MPA_PRESSURE, default=None,
              help="Target punch pressure, MPa (0 < p <= 2000).")
@click.option("--no-unload", is_flag=True, help="Stop at the end of loading.")
@click.option("--eject", is_flag=True,
              help="After unloading, push the tablet out of the die and add the risk "
                   "read-out (column: the ejection force while the tablet is in the die; "
                   "fem: the exit and the free tablet; not the point model).")
@click.option("--increments", type=INCREMENTS, default=None,
              help="Loading increments, 5..100000 (default: 200 point, 100 column and FEM).")
@click.option("--budget", type=BUDGET, default=300.0, show_default=True,
              help="FEM wall-clock budget, s: the FEM stops with a status (exit 3, result "
                   "written) once its loading, or its unloading, has run this long (checked "
                   "between increments; building the mesh is not counted).")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Result file (netCDF).")
@_user_errors
def simulate(card, model, mesh, press_file, friction, single_ended, to_density, to_pressure,
             no_unload, eject, increments, budget, output):
    """Simulate die compaction of the formulation CARD."""
    if (to_density is None) == (to_pressure is None):
        raise UserError("give exactly one of --to-density and --to-pressure")
    refuse_overwrite(output, [card, press_file])
    from screening.simulation.run_card import simulate_card

    res = simulate_card(
        card, model=model, mesh=mesh, press_file=press_file, friction=friction,
        single_ended=single_ended, to_density=to_density,
        to_pressure=None if to_pressure is None else to_pressure * MPA,
        unload=not no_unload, eject=eject, increments=increments, budget=budget,
        output=output,
    )
    peak = float(res["sigma_top"].max()) / MPA
    click.echo(
        f"{model}: {res.attrs['status']}; peak punch stress {peak:.2f} MPa, in-die density "
        f"{float(res['rho_m'].max()):.4f}, {res.sizes['step']} steps in "
        f"{res.attrs['wall_time_s']:.3f} s -> {output}"
    )
    if eject:
        f, st = float(res["peak_eject_force"]), float(res["peak_eject_stress"]) / MPA
        line = (f"ejection: peak force {f:.1f} N, peak ejection stress {st:.3g} MPa, "
                f"residual wall stress {float(res['residual_wall_stress']) / MPA:.3g} MPa, "
                f"capping index {float(res['capping_index']):.3g}")
        if model == "column":
            line += (" (the column ejects while the tablet is wholly in the die: no exit, "
                     "no free tablet, no recovery)")
        click.echo(line)
    if res.attrs["status"] != "ok":
        sys.exit(3)


@click.command()
@click.argument("card", type=click.Path(dir_okay=False))
@click.option("--press", "press_file", type=click.Path(dir_okay=False), default=None,
              help="Press and tooling description (TOML).")
@click.option("--friction", type=FRICTION, default=None,
              help="Die-wall friction coefficient, 0..2.")
@click.option("--single-ended", is_flag=True, help="Only the upper punch moves.")
@click.option("--to-pressure", type=MPA_PRESSURE, default=150.0, show_default=True,
              help="Peak punch pressure, MPa (0 < p <= 2000).")
@click.option("--eject", is_flag=True,
              help="Eject after unloading at every level that can (column: while the tablet "
                   "is wholly in the die; FEM: the exit and the free tablet; the point "
                   "model cannot) and add the ejection read-out's errors against the finest "
                   "FEM.")
@click.option("--levels", default=None,
              help="Comma-separated levels, the last the reference: point, column, coarse, "
                   "standard, fine or an FEM mesh NRxNZ (default: point,column,coarse,"
                   "standard,fine).")
@click.option("-o", "--output", type=click.Path(dir_okay=False), default=None,
              help="Write the table as netCDF.")
@_user_errors
def fidelity(card, press_file, friction, single_ended, to_pressure, eject, levels, output):
    """Run every fidelity level on the same press and print the speed/accuracy trade."""
    if output:
        refuse_overwrite(output, [card, press_file])
    from screening.simulation.fidelity import LEVELS, check_levels, parse_levels

    levels = LEVELS if levels is None else parse_levels(levels)
    check_levels(levels, eject)
    from dataclasses import replace

    from screening.cards.card import card_table, read_card
    from screening.io.netcdf import stamp, write_atomic
    from screening.io.press_file import read_press
    from screening.simulation.fidelity import fidelity_table, format_eject_table, format_table
    from solver.die.press import Press

    c = read_card(card)
    rho0 = float(c.attrs["fill_density"])
    press = read_press(press_file, float(c.attrs["true_density"]), rho0) if press_file \
        else Press()
    if single_ended:
        press = replace(press, double_ended=False)
    if friction is not None:
        press = replace(press, friction=friction)
    with click.progressbar(length=len(levels), label="fidelity levels", file=sys.stderr) as bar:
        ds = fidelity_table(card_table(c, card), rho0, press, to_pressure=to_pressure * MPA,
                            wall_friction=float(c.attrs["wall_friction"]), levels=levels,
                            progress=lambda: bar.update(1), eject=eject)
    click.echo(format_table(ds))
    if eject:
        click.echo(format_eject_table(ds))
    if output:
        write_atomic(stamp(ds, "tabletscreen fidelity trade", {"card": card}), output)
