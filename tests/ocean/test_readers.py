"""Readers and writers of the cavity dataset on the real MITgcm output (isomip, piglike).

Expected numbers come from the folders' README.txt files and from the raw files themselves,
read independently with numpy (``mdscopy.read_field``).
"""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr
from support import copy_run, read_field, write_diagnostics_file

from icenav.config import DataConfig
from icenav.errors import CavityDataError, MissionError
from icenav.ocean import Cavity
from icenav.ocean.files import open_cavity, read_dataset, save_dataset
from icenav.ocean.mitgcm import (
    open_mitgcm,
    parse_namelist,
    read_mitgcm_dataset,
    read_run_parameters,
)
from icenav.ocean.sources import open_source, source_kind

PIG_DT, ISO_DT = 300.0, 1800.0
PIG_ITERS = [77760, 77832, 77904]


@pytest.fixture(scope="module")
def pig(piglike_dir):
    return read_mitgcm_dataset(piglike_dir, delta_t=PIG_DT)


@pytest.fixture(scope="module")
def iso(isomip_dir):
    return read_mitgcm_dataset(isomip_dir, delta_t=ISO_DT)


@pytest.fixture(scope="module")
def pig_cavity(pig):
    return Cavity(pig)


@pytest.fixture(scope="module")
def iso_cavity(iso):
    return Cavity(iso)


@pytest.fixture(scope="module")
def pig_subset(piglike_dir):
    return read_mitgcm_dataset(piglike_dir, delta_t=PIG_DT, iters=PIG_ITERS)


# ----------------------------------------------------------------------------- dims and times
def test_piglike_dimensions_times_and_grid(pig):
    assert dict(pig.sizes) == {"time": 60, "time_tracer": 15, "Z": 36, "Zl": 36, "Zp1": 37,
                               "YC": 25, "YG": 25, "XC": 50, "XG": 50}
    assert pig.attrs["icenav_geometry"] == "cartesian"
    assert pig["time"].dtype == np.float64
    assert pig["time"].values[0] == 23_328_000.0
    assert pig["time"].values[-1] == 24_602_400.0
    np.testing.assert_array_equal(np.diff(pig["time"].values), 21_600.0)
    np.testing.assert_array_equal(pig["iter"].values, 77760 + 72 * np.arange(60))
    # T and S daily: their own axis
    assert pig["THETA"].dims == ("time_tracer", "Z", "YC", "XC")
    assert pig["time_tracer"].values[0] == 23_328_000.0
    np.testing.assert_array_equal(np.diff(pig["time_tracer"].values), 86_400.0)
    np.testing.assert_array_equal(pig["XC"].values, 1000.0 + 2000.0 * np.arange(50))
    np.testing.assert_array_equal(pig["XG"].values, 2000.0 * np.arange(50))
    np.testing.assert_array_equal(pig["Z"].values, -15.0 - 30.0 * np.arange(36))
    np.testing.assert_array_equal(pig["Zp1"].values, -30.0 * np.arange(37))
    np.testing.assert_array_equal(pig["drF"].values, 30.0)


def test_isomip_dimensions_times_and_detected_spherical_grid(iso, isomip_dir):
    assert dict(iso.sizes) == {"time": 12, "time_tracer": 12, "Z": 30, "Zl": 30, "Zp1": 31,
                               "YC": 100, "YG": 100, "XC": 50, "XG": 50}
    # no `data` namelist in the folder and no geometry argument: detected from DXG/DYG
    assert not (isomip_dir / "data").exists()
    assert iso.attrs["icenav_geometry"] == "sphericalpolar"
    assert iso["time"].values[0] == 63_072_000.0
    assert iso["time"].values[-1] == 64_022_400.0
    np.testing.assert_array_equal(np.diff(iso["time"].values), 86_400.0)
    # native degrees are kept; CGrid projects
    np.testing.assert_allclose(iso["XC"].values, 0.15 + 0.3 * np.arange(50), atol=1e-5)
    np.testing.assert_allclose(iso["YG"].values, -80.0 + 0.1 * np.arange(100), atol=1e-4)
    assert iso["XC"].attrs["units"] == "degrees_east"


def test_velocities_are_lazy_with_one_chunk_per_snapshot_and_match_the_files(pig, piglike_dir):
    for name in ("U", "V", "W"):
        data = pig[name].data
        assert hasattr(data, "dask")
        assert data.chunks == ((1,) * 60, (36,), (25,), (50,))
    assert pig["THETA"].data.chunks[0] == (1,) * 15
    for name, hfac in (("U", "hFacW"), ("V", "hFacS"), ("W", "hFacC")):
        raw = read_field(piglike_dir, f"{name}.0000078120")
        expected = np.where(read_field(piglike_dir, hfac) > 0, raw, 0.0)
        np.testing.assert_array_equal(pig[name].isel(time=snapshot_index(pig, 78120)).values,
                                      expected)
    raw_t = read_field(piglike_dir, "T.0000078048")
    np.testing.assert_array_equal(pig["THETA"].isel(time_tracer=1).values,
                                  np.where(read_field(piglike_dir, "hFacC") > 0, raw_t, 0.0))


def snapshot_index(ds: xr.Dataset, iteration: int) -> int:
    return int(np.flatnonzero(ds["iter"].values == iteration)[0])


def test_iters_selects_velocity_snapshots_and_tracers_within_their_span(piglike_dir):
    ds = read_mitgcm_dataset(piglike_dir, delta_t=PIG_DT, iters=[78120, 77832, 78048])
    np.testing.assert_array_equal(ds["time"].values, np.array([77832, 78048, 78120]) * PIG_DT)
    np.testing.assert_array_equal(ds["time_tracer"].values, [78048 * PIG_DT])


# ----------------------------------------------------------------------------- geometry
def test_piglike_geometry_facts(pig_cavity):
    geo, grid = pig_cavity.geometry, pig_cavity.grid
    assert geo.wet.sum() == 1020
    ice_columns = np.flatnonzero(geo.ice.any(axis=0))
    open_columns = np.flatnonzero((geo.wet & ~geo.ice).any(axis=0))
    assert grid.xc[ice_columns[0]] == 21_000.0  # first ice-covered cell centre
    assert grid.xc[open_columns[-1]] == 19_000.0
    wet_columns = np.flatnonzero(geo.wet.any(axis=0))
    last = wet_columns[-1]
    assert grid.xc[last] == 93_000.0
    np.testing.assert_allclose(geo.thickness[geo.wet[:, last], last], 60.0, atol=1e-3)
    np.testing.assert_allclose(geo.thickness[geo.wet & ~geo.ice], 1050.0, atol=1e-3)
    assert geo.grounding_line[:, last].sum() == geo.wet[:, last].sum()


def test_isomip_geometry_facts(iso_cavity):
    geo = iso_cavity.geometry
    assert geo.wet.sum() == 4851
    assert geo.ice.sum() == 4851  # ice everywhere: no open ocean, no ice front
    assert not geo.ice_front.any()
    assert not geo.wet[0].any() and not geo.wet[:, 0].any()  # the two walls
    np.testing.assert_allclose(geo.ceiling[1, 1:], -681.25, atol=1e-3)  # southernmost water row
    np.testing.assert_allclose(geo.floor[geo.wet], -900.0, atol=1e-3)
    np.testing.assert_allclose(geo.thickness[1, 1:], 218.75, atol=1e-3)
    np.testing.assert_allclose(geo.thickness[geo.wet].max(), 700.0, atol=1e-3)


@pytest.mark.parametrize("name", ["pig", "iso"])
def test_geometry_from_hfac_alone_matches_the_models_surfaces(name, request):
    """Ceiling/floor derived from hFacC (partial cells) equal rSurfC/rLowC, thickness = Depth."""
    ds = request.getfixturevalue(name)
    with_draft = Cavity(ds).geometry
    from_cells = Cavity(ds.drop_vars(["rSurfC"])).geometry
    wet = from_cells.wet
    r_surf, r_low, depth = (ds[n].values for n in ("rSurfC", "rLowC", "Depth"))
    for geo in (with_draft, from_cells):
        np.testing.assert_allclose(geo.ceiling[wet], r_surf[wet], atol=1e-3)
        np.testing.assert_allclose(geo.floor[wet], r_low[wet], atol=1e-3)
        np.testing.assert_allclose(geo.thickness[wet], depth[wet], atol=1e-3)
    np.testing.assert_array_equal(with_draft.ceiling[wet], r_surf[wet])
    # Depth is the water column, not the sea-bed depth, wherever there is ice
    assert np.all(depth[from_cells.ice] < -r_low[from_cells.ice])
    # the columns next to the grounding line (or the grounding wall) have partial cells
    near = from_cells.ice_wall
    hfac = ds["hFacC"].values
    k_top = np.argmax(hfac > 0, axis=0)
    top_fraction = np.take_along_axis(hfac, k_top[None], axis=0)[0]
    assert np.any(top_fraction[near] < 1.0)
    np.testing.assert_allclose(from_cells.ceiling[near], r_surf[near], atol=1e-3)


def test_diagnostics_files_holding_several_fields(piglike_dir, pig, tmp_path):
    folder = copy_run(piglike_dir, tmp_path / "diag", [], prefixes=())
    for iteration in PIG_ITERS[:2]:
        fields = {name: read_field(piglike_dir, f"{state}.{iteration:010d}")
                  for name, state in (("UVEL", "U"), ("VVEL", "V"), ("WVEL", "W"))}
        fields["THETA"] = read_field(piglike_dir, "T.0000077760")
        write_diagnostics_file(folder, "dynDiag", iteration, fields)
    with pytest.raises(CavityDataError, match="no snapshot files for velocity U"):
        read_mitgcm_dataset(folder, delta_t=PIG_DT)
    ds = read_mitgcm_dataset(folder, delta_t=PIG_DT, prefix=["dynDiag"])
    np.testing.assert_array_equal(ds["time"].values, np.array(PIG_ITERS[:2]) * PIG_DT)
    for name in ("U", "V", "W"):
        np.testing.assert_array_equal(ds[name].values, pig[name].isel(time=[0, 1]).values)
    # a tracer written with the velocities still gets its own axis
    assert ds["THETA"].dims[0] == "time_tracer"
    np.testing.assert_array_equal(ds["time_tracer"].values, ds["time"].values)
    with pytest.raises(CavityDataError, match=r"no snapshot files Eta\.<iteration>\.data"):
        read_mitgcm_dataset(folder, delta_t=PIG_DT, prefix=["dynDiag", "Eta"])


# ----------------------------------------------------------------------------- tracers, draft
def test_ice_draft_from_a_shelfice_topography_file(isomip_dir, iso, tmp_path):
    folder = copy_run(isomip_dir, tmp_path / "iso", [35040], prefixes=("U", "V", "W"),
                      skip=("rSurfC", "rSurfW", "rSurfS"))
    truth = iso["rSurfC"].values
    wet = iso["hFacC"].values.max(axis=0) > 0
    no_draft = read_mitgcm_dataset(folder, delta_t=ISO_DT)
    assert "rSurfC" not in no_draft
    explicit = read_mitgcm_dataset(folder, delta_t=ISO_DT, ice_draft_file="icetopo.exp1")
    (folder / "data.shelfice").write_text(
        " &SHELFICE_PARM01\n # the draft\n SHELFICEtopoFile = 'icetopo.exp1',\n &\n")
    from_namelist = read_mitgcm_dataset(folder, delta_t=ISO_DT)
    # float32 copy of the same draft: the element size is told from the file size
    raw = np.fromfile(isomip_dir / "icetopo.exp1", dtype=">f8").reshape(100, 50)
    raw.astype(">f4").tofile(folder / "draft32.bin")
    single = read_mitgcm_dataset(folder, delta_t=ISO_DT, ice_draft_file=folder / "draft32.bin")
    for ds in (explicit, from_namelist, single):
        draft = ds["rSurfC"].values
        np.testing.assert_allclose(draft[wet], raw[wet], atol=1e-3)
        assert np.all(draft[~wet] == 0.0)
        # the input draft is within hFacMin * drF (0.05 * 30 m) of the model's effective one
        assert np.abs(draft - truth)[wet].max() <= 1.5
        geo = Cavity(ds).geometry
        np.testing.assert_allclose(geo.ceiling[1, 1:], -681.25, atol=1e-3)


def test_data_namelist_gives_time_step_and_geometry(piglike_dir, tmp_path):
    folder = copy_run(piglike_dir, tmp_path / "pig", PIG_ITERS[:2], prefixes=("U", "V", "W"))
    (folder / "data").write_text(
        "# Model parameters\n &PARM01\n tRef = 36*-1.9,\n usingCartesianGrid = .TRUE.,\n &\n"
        " &PARM03\n nIter0 = 77760,\n deltaTmom = 150.,\n"
        " DELTAT = 3.d2 ,   ! time step\n # deltaT=600.,\n &\n")
    ds = read_mitgcm_dataset(folder)
    np.testing.assert_array_equal(ds["time"].values, np.array(PIG_ITERS[:2]) * 300.0)
    assert ds.attrs["icenav_geometry"] == "cartesian"
    assert ds.attrs["mitgcm_delta_t"] == 300.0


@pytest.mark.parametrize(("text", "delta_t", "geometry"), [
    ("&PARM03\n deltaT=300.,\n &", 300.0, "cartesian"),
    ("&parm03 deltat = 1.8E+03, nTimeSteps=10 /", 1800.0, "cartesian"),
    (" deltaTClock= 60., deltaT=30.,\n usingSphericalPolarGrid=.true.,", 60.0, "sphericalpolar"),
    ("! deltaT=5.\n deltaTtracer = 4.5D2,\n usingCurvilinearGrid=T,", 450.0, "curvilinear"),
    (" deltaTmom=100., # deltaT = 2.\n", 100.0, "cartesian"),
    (" xgOrigin=0., delX=50*2.E3,\n", None, "cartesian"),
])
def test_run_parameters_from_namelist_text(tmp_path, text, delta_t, geometry):
    (tmp_path / "data").write_text(text)
    run = read_run_parameters(tmp_path)
    assert run.delta_t == delta_t
    assert run.geometry == geometry


def test_parse_namelist_keeps_quoted_text_and_last_setting():
    values = parse_namelist(" a = 'x!y#z', b=1,\n b=2, c='' \n")
    assert values == {"a": "'x!y#z'", "b": "2", "c": "''"}


# ----------------------------------------------------------------------------- files
@pytest.mark.parametrize("suffix", [".nc", ".zarr"])
def test_round_trip_keeps_every_value_and_attribute(pig_subset, tmp_path, suffix):
    path = save_dataset(pig_subset, tmp_path / f"cavity{suffix}")
    assert path == tmp_path / f"cavity{suffix}"
    back = read_dataset(path)
    xr.testing.assert_identical(back, pig_subset)
    for name, var in pig_subset.variables.items():
        assert back[name].dtype == var.dtype, name
        assert back[name].attrs == var.attrs, name
    assert back.attrs == pig_subset.attrs
    assert back["U"].data.chunks[0] == (1, 1, 1)
    # saving again over the existing output replaces it; no temporary files stay behind
    save_dataset(pig_subset.isel(time=[0, 2]), path)
    assert read_dataset(path).sizes["time"] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"cavity{suffix}"]
    cavity = open_cavity(path)
    np.testing.assert_array_equal(cavity.flow.times, pig_subset["time"].values[[0, 2]])
    np.testing.assert_array_equal(cavity.geometry.ceiling, Cavity(pig_subset).geometry.ceiling)


def test_open_source_dispatches_on_the_kind_of_source(piglike_dir, tmp_path):
    folder = copy_run(piglike_dir, tmp_path / "run", PIG_ITERS[:2], prefixes=("U", "V", "W"))
    from_folder = open_source(DataConfig(path=str(folder), delta_t_s=PIG_DT))
    assert isinstance(from_folder, Cavity) and from_folder.dataset.sizes["time"] == 2
    mitgcm = open_mitgcm(folder, delta_t=PIG_DT, cyclic=True)
    assert mitgcm.flow.cyclic and mitgcm.dataset.attrs["icenav_cyclic"] == 1
    saved = save_dataset(mitgcm.dataset, tmp_path / "out.nc")
    reopened = open_source(DataConfig(path=str(saved)))
    assert reopened.flow.cyclic  # from the file's icenav_cyclic
    assert not open_source(DataConfig(path=str(saved), cyclic=False)).flow.cyclic
    np.testing.assert_array_equal(reopened.dataset["U"].values, mitgcm.dataset["U"].values)
    assert [source_kind(DataConfig(path=p)) for p in (str(folder), str(saved), "x.zarr")] == \
        ["mitgcm", "netcdf", "zarr"]
    assert source_kind(DataConfig()) == "synthetic"
    (tmp_path / "notes.txt").write_text("not a cavity")
    for bad, message in ((tmp_path / "notes.txt", "not a cavity source"),
                         (tmp_path / "absent", "no such file or folder")):
        with pytest.raises(MissionError, match=f"data.path = .*: {message}"):
            open_source(DataConfig(path=str(bad)))
    (tmp_path / "empty").mkdir()
    with pytest.raises(CavityDataError, match="empty"):
        open_source(DataConfig(path=str(tmp_path / "empty"), delta_t_s=PIG_DT))
