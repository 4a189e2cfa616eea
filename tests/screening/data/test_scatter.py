"""The replicate scatter of a data set (issue 14): known scatter in, the same out; stored
on the parametrised card and read back, the default where a card has none."""

import json
import math

import numpy as np

from screening.data.dataset import read_dataset
from screening.data.scatter import replicate_scatter, scatter_of
from screening.uncertainty import load_calibration
from screening.virtual_press.library import benchmark_library_dir
from tests.screening.library_cards import library_card

CAL = load_calibration()


def dataset(name):
    return read_dataset(benchmark_library_dir() / f"{name}.nc")


def test_replicate_scatter_of_replicates_scaled_by_known_factors():
    """Replicates made identical, then each one's punch stress scaled by exp(eps k): the
    scatter of the pressure to the tablet's level is eps sd(k), of everything else 0."""
    ds = dataset("MCC100")
    same = ds.copy(deep=True)
    for v in same.data_vars:
        if "replicate" in same[v].dims:
            same[v].values[:] = same[v].isel(replicate=[0]).values
    eps = 0.02
    k = np.arange(ds.sizes["replicate"], dtype=float)
    same["sigma_top"].values[:] = same["sigma_top"].values * np.exp(eps * k)[None, :, None]
    s = replicate_scatter(same)
    n = ds.sizes["replicate"]
    want = eps * np.std(k, ddof=1)
    assert np.allclose(s["sd_peak_pressure"], want, rtol=1e-3)
    assert np.allclose(s["peak_pressure"], want / math.sqrt(n), rtol=1e-3)
    for q in ("rho_out", "residual_sigma_r"):
        assert np.allclose(s[q], 0.0, atol=1e-6), q
    # the data set's own replicates: a positive scatter, pressure to 1 %, density 0.2 %
    own = replicate_scatter(ds)
    assert len(own["rho_m"]) == ds.sizes["tablet"]
    assert 0 < np.nanmax(own["peak_pressure"]) < 0.01
    assert 0 < np.nanmax(own["rho_out"]) < 0.002
    assert 0.0 < own["replicate_l1"] < 0.05


def test_parametrised_card_carries_its_scatter_and_a_card_without_takes_the_default():
    cards = {"MCC100": library_card("MCC100")}
    s = scatter_of(cards["MCC100"], CAL.default())
    raw = json.loads(cards["MCC100"].attrs["replicate_scatter"])
    assert s.source == "replicates"
    assert np.allclose(s.at("peak_pressure", raw["rho_m"]), raw["peak_pressure"])
    bare = cards["MCC100"].copy()
    bare.attrs = {k: v for k, v in bare.attrs.items() if k != "replicate_scatter"}
    d = scatter_of(bare, CAL.default())
    assert d.source == "default"
    assert d.at("peak_pressure", [0.8])[0] == CAL.default_scatter["peak_pressure"]
