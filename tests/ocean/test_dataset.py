"""The cavity dataset's schema helpers: coarsening a record onto a grid twice as coarse keeps
the volume transport through every face that stays open, and the land mask by majority."""

from __future__ import annotations

import numpy as np
import pytest

from icenav.config import SyntheticConfig
from icenav.ocean.analytic import make_dataset
from icenav.ocean.cavity import Cavity
from icenav.ocean.dataset import coarsen_dataset
from icenav.ocean.synthetic import make_synthetic_dataset


def test_coarsening_a_uniform_flow_keeps_it():
    hfac = np.ones((4, 8, 12))
    hfac[0] = 0.0
    ds = make_dataset(shape=(4, 8, 12), spacing=(25.0, 1000.0, 1000.0), hfac_c=hfac,
                      u=lambda x, y, z, t: 0.03 + 0 * x, v=lambda x, y, z, t: -0.01 + 0 * x)
    coarse = Cavity(coarsen_dataset(ds, 2))
    assert coarse.grid.shape == (4, 4, 6)
    np.testing.assert_allclose(coarse.grid.xg, np.arange(0, 12000, 2000.0))
    np.testing.assert_allclose(coarse.grid.xc, np.arange(1000, 12000, 2000.0))
    open_u = coarse.dataset["hFacW"].values > 0
    np.testing.assert_allclose(coarse.dataset["U"].values[:, open_u], 0.03, rtol=1e-6)
    open_v = coarse.dataset["hFacS"].values > 0
    np.testing.assert_allclose(coarse.dataset["V"].values[:, open_v], -0.01, rtol=1e-6)
    assert coarse.source.endswith("coarsened x2")


def test_coarse_faces_carry_the_fine_transport():
    ds = make_synthetic_dataset(SyntheticConfig(duration_days=1.0))
    coarse = coarsen_dataset(ds, 2)
    dy = 2000.0  # the synthetic cell
    u, hw = ds["U"].values, ds["hFacW"].values
    fine = (u[..., ::2] * hw[None, ..., ::2] * dy)
    fine = fine.reshape(fine.shape[0], fine.shape[1], -1, 2, fine.shape[-1]).sum(axis=3)
    coarse_transport = coarse["U"].values * coarse["hFacW"].values[None] * 2 * dy
    kept = coarse["hFacW"].values > 0
    scale = np.abs(fine).max()
    np.testing.assert_allclose(coarse_transport[:, kept], fine[:, kept], atol=1e-6 * scale)
    # the land mask: a coarse cell is water where most of its block is
    wet_fraction = (ds["hFacC"].values > 0).reshape(ds.sizes["Z"], coarse.sizes["YC"], 2,
                                                    coarse.sizes["XC"], 2).mean(axis=(2, 4))
    np.testing.assert_array_equal(coarse["hFacC"].values > 0, wet_fraction > 0.5)


def test_bad_factors_are_refused():
    ds = make_dataset(shape=(4, 6, 6))
    for factor in (1, 2.0, True):
        with pytest.raises(ValueError, match="factor must be a whole number"):
            coarsen_dataset(ds, factor)
    with pytest.raises(ValueError, match="fewer than 2 x 2 blocks"):
        coarsen_dataset(ds, 4)
