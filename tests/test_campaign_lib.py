"""Helpers for the campaign tests: a library of MCC, DCPD and STA cards in a folder,
copied from the bundled ``campaigns/library/``."""

from __future__ import annotations

import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BUNDLED = ROOT / "campaigns" / "library"
FILES = {"MCC": "mcc-ph102.nc", "DCPD": "dcpd.nc", "STA": "sta.nc"}


def make_library(folder: Path) -> Path:
    """Copy mcc-ph102.nc, dcpd.nc and sta.nc into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for name in FILES.values():
        if not (folder / name).is_file():
            shutil.copy(BUNDLED / name, folder / name)
    return folder


def write_campaign(folder: Path, text: str, name: str = "camp.toml") -> Path:
    """A campaign file next to a ``library/`` folder of the three cards."""
    folder = Path(folder)
    make_library(folder / "library")
    path = folder / name
    path.write_text(text)
    return path


def lattice_campaign(model: str, m: int, to_density, *, mesh: str | None = None,
                     dispatch: str = "") -> str:
    """A ternary {m} lattice campaign on the ``library/`` cards, run in ``run/``;
    ``dispatch`` is the body of an optional ``[dispatch]`` table."""
    levels = ", ".join(f"{r:g}" for r in to_density)
    return (f'components = ["MCC", "DCPD", "STA"]\nlibrary = ["library/*.nc"]\n'
            f'[targets]\ndesign = "lattice"\nm = {m}\n[stages]\nto_density = [{levels}]\n'
            f'[scene]\nmodel = "{model}"\n' + (f'mesh = "{mesh}"\n' if mesh else "")
            + '[output]\nrun_dir = "run"\n' + (f"[dispatch]\n{dispatch}\n" if dispatch else ""))
