"""Helpers for the campaign tests: a library of MCC, DCPD and STA cards in a folder.

The bundled ``campaigns/library/{dcpd,sta}.nc`` are used when present; otherwise the
cards are built from the ground truth of :mod:`screening.groundtruth` (route measured).
"""

from __future__ import annotations

import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BUNDLED = ROOT / "campaigns" / "library"
FILES = {"MCC": "mcc-ph102.nc", "DCPD": "dcpd.nc", "STA": "sta.nc"}


def ground_truth_card(component: str):
    from screening.formulation import add_sigma_functions, make_card
    from screening.groundtruth import ground_truth

    table, true_density, fill, mu = ground_truth(component)
    card = make_card(table, true_density=true_density, fill_density=fill, wall_friction=mu,
                     composition={component: 1.0}, route="measured",
                     sources=["screening.groundtruth (test library)"])
    return add_sigma_functions(card)


def make_library(folder: Path) -> Path:
    """Write mcc-ph102.nc, dcpd.nc and sta.nc into ``folder`` (built if not bundled)."""
    from screening.formulation import write_card

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for comp, name in FILES.items():
        if (folder / name).is_file():
            continue
        if (BUNDLED / name).is_file():
            shutil.copy(BUNDLED / name, folder / name)
        else:
            write_card(ground_truth_card(comp), folder / name)
    return folder


def write_campaign(folder: Path, text: str, name: str = "camp.toml") -> Path:
    """A campaign file next to a ``library/`` folder of the three cards."""
    folder = Path(folder)
    make_library(folder / "library")
    path = folder / name
    path.write_text(text)
    return path
