"""The benchmark library's formulations parametrised once per test session.

Parametrising a library data set runs one FEM ejection of its card (the wall friction's
sensor-sweep refinement), so the modules that need the library's cards share them; each
call returns copies, which a test may change freely.
"""

from __future__ import annotations

import functools

import xarray as xr

from screening.data.dataset import read_dataset
from screening.parametrise import parametrise
from screening.virtual_press.library import benchmark_library_dir


def library_names() -> list[str]:
    return sorted(p.stem for p in benchmark_library_dir().glob("*.nc"))


@functools.cache
def _parametrised(name: str) -> tuple[xr.Dataset, xr.Dataset]:
    ds = read_dataset(benchmark_library_dir() / f"{name}.nc")
    return parametrise(ds, where=name), ds


def library_card(name: str) -> xr.Dataset:
    """The default card of the library formulation ``name`` (a copy)."""
    return _parametrised(name)[0].copy(deep=True)


def library_dataset(name: str) -> xr.Dataset:
    """The data set of the library formulation ``name`` (a copy)."""
    return _parametrised(name)[1].copy(deep=True)
