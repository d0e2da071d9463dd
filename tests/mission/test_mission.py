"""Mission files: the schema's rules (each reported with its key path and what is allowed, all at
once), --set key paths, the generated default file, polygon end regions, and the checks against
the data (strides, end regions, start, record length). Property tests feed random and malformed
documents to the reader: a valid mission or a MissionError, nothing else."""

from __future__ import annotations

import copy
import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support import RULES, TINY_DOCUMENT

from icenav.config import (
    DataConfig,
    EndRegionConfig,
    ExperimentConfig,
    FleetConfig,
    FullMissionConfig,
    LocalisationConfig,
    Mission,
    PlanConfig,
    PlannerConfig,
    StartConfig,
    SyntheticConfig,
    VehicleConfig,
)
from icenav.errors import MissionError
from icenav.mission import (
    field_docs,
    load_mission,
    render_mission,
    resolve,
    set_key,
    validate,
)
from icenav.ocean.analytic import make_dataset
from icenav.ocean.cavity import Cavity
from icenav.ocean.regions import Region, build_region

MODELS = (Mission, DataConfig, PlanConfig, StartConfig, EndRegionConfig, VehicleConfig,
          PlannerConfig, LocalisationConfig, ExperimentConfig, SyntheticConfig, FleetConfig,
          FullMissionConfig)


def problems_of(document: dict) -> list[str]:
    with pytest.raises(MissionError) as caught:
        validate(document)
    return caught.value.problems


def tiny(**sections) -> dict:
    """The tiny mission document with ``sections`` merged in (section -> {key: value})."""
    document = copy.deepcopy(TINY_DOCUMENT)
    for name, values in sections.items():
        if isinstance(values, dict):
            document.setdefault(name, {}).update(values)
        else:
            document[name] = values
    return document


# ----------------------------------------------------------------------------- generated file
@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.__name__)
def test_every_key_is_documented(model):
    """The default file is generated from the docstrings, so every field needs its entry."""
    docs = field_docs(model)
    missing = [name for name in model.model_fields if not docs.get(name)]
    assert not missing, f"{model.__name__}: fields without an Attributes entry: {missing}"


def test_default_file_loads_back_to_the_defaults(tmp_path):
    text = render_mission(Mission())
    path = tmp_path / "mission.toml"
    path.write_text(text)
    assert load_mission(path) == Mission()
    # every key of every section is in the file, with its default (None keys commented out)
    document = tomllib.loads(text)
    assert document["planner"] == PlannerConfig().model_dump()
    assert document["data"]["synthetic"] == SyntheticConfig().model_dump()
    assert set(document["experiment"]) == set(ExperimentConfig.model_fields) - {
        "release_window_days", "oracle_stride_z_m"}  # not set: commented out
    assert "# oracle_stride_z_m = 10.0" in text
    assert "# delta_t_s = " in text and "# position = [" in text
    assert "γ per decision step, in (0, 1)" in text and "[number, > 0, < 1]" in text


def test_a_full_mission_round_trips(tmp_path):
    data_file = tmp_path / "cavity.nc"
    mission = Mission(
        data=DataConfig(path=str(data_file), delta_t_s=None, cyclic=True),
        planner=PlannerConfig(discount=0.95, stride_xy_m=840.0),
        experiment=ExperimentConfig(policies=("mdp", "qmdp"), rollouts=7),
        start=StartConfig(position=(1.5, -2.25, -300.0), automatic="forecast"),
        fleet=FleetConfig(vehicles=7, release_spread_m=0.0),
        full_mission=FullMissionConfig(dwell_days=30.0, battery_kj=2500.0, recovery=(
            EndRegionConfig(name="ship", box=(0.0, 5.0, 0.0, 5.0)))),
        end_regions=(EndRegionConfig(name="a", box=(0.0, 1.0, 2.0, 3.0), zmin_m=-500.0),
                     EndRegionConfig(name="b", polygon=((0, 0), (1, 0), (0.5, 2)), reward=5.0),
                     EndRegionConfig(name="gz", grounding_zone_km=2.5)))
    path = tmp_path / "full.toml"
    path.write_text(render_mission(mission))
    assert load_mission(path) == mission
    assert load_mission(path).end_regions[1].polygon == ((0.0, 0.0), (1.0, 0.0), (0.5, 2.0))


def test_relative_data_path_is_relative_to_the_mission_file(tmp_path):
    (tmp_path / "sub").mkdir()
    path = tmp_path / "sub" / "m.toml"
    path.write_text('[data]\npath = "../runs/pig"\n')
    assert load_mission(path).data.path == str((tmp_path / "sub" / "../runs/pig").absolute())


# ----------------------------------------------------------------------------- schema rules
@pytest.mark.parametrize(("document", "fragments"), RULES,
                         ids=[str(r[0])[:60] for r in RULES])
def test_each_rule_names_its_key_path_and_what_is_allowed(document, fragments):
    problems = problems_of(document)
    text = "\n".join(problems)
    for fragment in fragments:
        assert fragment in text, (fragment, problems)


def test_all_problems_are_reported_at_once():
    document = {}
    for rule, _ in RULES[:12]:
        for section, values in rule.items():
            document.setdefault(section, {}).update(values)
    problems = problems_of(document)
    assert len(problems) >= 9  # rules on the same key override each other here
    for path in ("planer", "planner.stride_xy", "planner.decision_period_h", "planner.discount",
                 "vehicle.ascent_rate_m_s", "vehicle.depth_rating_m", "experiment.rollouts",
                 "experiment.horizon_days"):
        assert any(p.startswith(path) for p in problems), (path, problems)


def test_file_problems(tmp_path):
    with pytest.raises(MissionError, match="no such mission file"):
        load_mission(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[planner\ndiscount = 0.9\n")
    with pytest.raises(MissionError, match=r"bad.toml: not valid TOML: .*line 1"):
        load_mission(bad)
    bad.write_bytes(b"\xff\xfe[planner]")
    with pytest.raises(MissionError, match="cannot be read"):
        load_mission(bad)


# ----------------------------------------------------------------------------- --set
def test_set_key_paths():
    mission = load_mission(sets=["planner.discount=0.9", "experiment.policies=['mdp']",
                                 "end_regions[0].reward=50", "data.synthetic.seed=3",
                                 "end_regions[1].name=box", "end_regions[1].box=[0, 1, 2, 3]",
                                 "start.position=[1, 2, -3.5]", "data.format=auto"],
                           overrides={"experiment.rollouts": 9})
    assert mission.planner.discount == 0.9 and mission.experiment.policies == ("mdp",)
    assert mission.end_regions[0] == EndRegionConfig(name="grounding_zone", reward=50.0)
    assert mission.end_regions[1] == EndRegionConfig(name="box", box=(0, 1, 2, 3))
    assert mission.data.synthetic.seed == 3 and mission.experiment.rollouts == 9
    assert mission.start.position == (1.0, 2.0, -3.5)


@pytest.mark.parametrize(("assignment", "fragment"), [
    ("planner.discont=0.9", "planner.discont: unknown key; did you mean 'discount'"),
    ("planner=0.9", "planner: expected a table"),
    ("planner.discount.x=1", "planner.discount is a single value"),
    ("end_regions.name=x", "end_regions is an array of tables"),
    ("end_regions[3].name=x", "index out of range"),
    ("planner[0]=1", "is a table, not an array"),
    ("experiment.cyclic=true", "experiment.cyclic: set data.cyclic instead"),
    ("start.position=[1,2", "is not a TOML value"),
    ("discount", "expected key.path=value"),
    ("planner..discount=1", "is not a key path"),
])
def test_set_problems_name_the_assignment(assignment, fragment):
    with pytest.raises(MissionError) as caught:
        load_mission(sets=[assignment])
    assert fragment in str(caught.value), str(caught.value)


def test_set_values_are_toml_or_text():
    document: dict = {}
    set_key(document, "data.path", "/runs/pig")  # bare text is a string
    set_key(document, "planner.discount", 0.5)
    assert document == {"data": {"path": "/runs/pig"}, "planner": {"discount": 0.5}}


# ----------------------------------------------------------------------------- polygon regions
def shelf_geometry():
    ds = make_dataset(shape=(4, 10, 10), spacing=(50.0, 1000.0, 1000.0))
    return Cavity(ds).geometry


def test_polygon_region_contains_its_interior_only():
    geometry = shelf_geometry()
    triangle = Region("t", 1.0, polygon=((2000.0, 2000.0), (8000.0, 2000.0), (2000.0, 8000.0)),
                      zmax=-20.0)
    x = np.array([3000.0, 4900.0, 5100.0, 7000.0, 3000.0, 3000.0])
    y = np.array([3000.0, 4900.0, 5100.0, 2500.0, 3000.0, 7500.0])
    z = np.array([-50.0, -50.0, -50.0, -50.0, -10.0, -50.0])
    # inside iff x + y < 10000 (the hypotenuse), x, y > 2000, and z <= -20
    expected = (x + y < 10000) & (x > 2000) & (y > 2000) & (z <= -20)
    np.testing.assert_array_equal(triangle.contains(geometry, x, y, z), expected)
    off_edges = np.linspace(1013.0, 8993.0, 33)  # no point on an edge of the triangle
    grid = np.meshgrid(off_edges, off_edges, [-60.0, -100.0], indexing="ij")
    inside = triangle.contains(geometry, *grid)
    assert inside.shape == grid[0].shape
    xx, yy, zz = grid
    np.testing.assert_array_equal(inside, geometry.navigable(xx, yy, zz) & (xx > 2000) &
                                  (yy > 2000) & (xx + yy < 10000))
    assert triangle.describe()["polygon_local_m"][1] == [8000.0, 2000.0]


def test_rectangle_polygon_equals_the_box():
    cavity = Cavity(make_dataset(shape=(4, 10, 10), spacing=(50.0, 1000.0, 1000.0)))
    planner = PlannerConfig()
    box = build_region(cavity.geometry, EndRegionConfig(name="b", box=(2500, 6500, 1500, 7500)),
                       planner)
    polygon = build_region(cavity.geometry, EndRegionConfig(
        name="p", polygon=((2500, 1500), (6500, 1500), (6500, 7500), (2500, 7500))), planner)
    xx, yy, zz = np.meshgrid(np.linspace(0, 10000, 41), np.linspace(0, 10000, 41),
                             [-25.0, -75.0], indexing="ij")
    off_edges = ~np.isin(xx, [2500, 6500]) & ~np.isin(yy, [1500, 7500])
    np.testing.assert_array_equal(box.contains(cavity.geometry, xx, yy, zz)[off_edges],
                                  polygon.contains(cavity.geometry, xx, yy, zz)[off_edges])
    assert box.reward == planner.end_reward and "box [2500.0" in box.description


# ----------------------------------------------------------------------------- against the data
@pytest.fixture(scope="module")
def tiny_mission() -> Mission:
    return validate(TINY_DOCUMENT)


def test_a_valid_mission_resolves(tiny_mission):
    resolved = resolve(tiny_mission, "run")
    assert [r.name for r in resolved.regions] == ["grounding_zone"]
    assert "grounding zone" in resolved.regions[0].description
    assert resolved.cavity.flow.cyclic


def test_data_problems_are_reported_at_once():
    document = tiny(
        planner={"stride_xy_m": 1e6, "stride_z_m": 5000.0},
        vehicle={"depth_rating_m": 300.0},
        start={"position": [30000.0, 45000.0, -500.0]},  # the land north of the cavity
        experiment={"horizon_days": 5.0},
        end_regions=[{"name": "gz"},
                     {"name": "land", "box": [24000.0, 36000.0, 42000.0, 54000.0]},
                     {"name": "deep", "box": [60000, 76000, 0, 38000], "zmin_m": -1100.0,
                      "zmax_m": -900.0}])
    document["data"]["cyclic"] = False
    with pytest.raises(MissionError) as caught:
        resolve(validate(document), "run")
    problems = caught.value.problems
    expected = ["planner.stride_xy_m = 1e+06: larger than the domain",
                "planner.stride_z_m = 5000: larger than the usable depth range",
                "end_regions[0] ('gz'): unreachable by the depth rating",
                "end_regions[1] ('land'): holds no navigable water",
                "end_regions[2] ('deep'): unreachable by the depth rating",
                "start.position = [30000.0, 45000.0, -500.0]: not in navigable water",
                "experiment.horizon_days = 5: the record spans 1.875 days (16 snapshots), "
                "shorter than the horizon: loop it with data.cyclic = true (--cyclic)"]
    assert len(problems) == len(expected), problems
    for fragment, problem in zip(expected, problems, strict=True):
        assert problem.startswith(fragment), (fragment, problem)


@pytest.mark.parametrize(("position", "fragment"), [
    ([40000.0, 20000.0, -100.0], "z is above the ice base / sea surface"),
    ([40000.0, 20000.0, -1000.0], "z is below the sea bed"),
    ([70000.0, 22000.0, -950.0], "lies inside the end region 'grounding_zone'"),
])
def test_start_problems(position, fragment):
    with pytest.raises(MissionError, match=fragment):
        resolve(validate(tiny(start={"position": position})), "run")


def test_region_finer_than_the_lattice():
    document = tiny(end_regions=[{"name": "speck", "box": [41000, 41500, 21000, 21500]}])
    with pytest.raises(MissionError, match="'speck' holds no lattice node at stride 4000"):
        resolve(validate(document), "solve")


def test_data_path_problems(tmp_path):
    nc = tmp_path / "cavity.nc"
    nc.write_bytes(b"not netcdf")
    cases = [
        ({"path": str(tmp_path / "nothing")}, "data.path = .*: no such file or folder"),
        ({"path": str(nc), "format": "zarr"}, 'data.format = "zarr" needs a path ending in .zarr'),
        ({"path": str(nc), "delta_t_s": 60.0}, "data.delta_t_s: applies only to MITgcm output"),
        ({"path": str(nc)}, "data.path: .*cavity.nc: cannot be read as NetCDF"),
        ({"path": str(tmp_path), "format": "mitgcm"}, "data.path: .*"),
    ]
    for data, pattern in cases:
        with pytest.raises(MissionError, match=pattern):
            resolve(validate({"data": data}), "data")


# ----------------------------------------------------------------------------- properties
SECTION_KEYS = {name: list(model.model_fields) for name, model in (
    ("data", DataConfig), ("plan", PlanConfig), ("vehicle", VehicleConfig),
    ("planner", PlannerConfig),
    ("localisation", LocalisationConfig), ("experiment", ExperimentConfig),
    ("start", StartConfig), ("fleet", FleetConfig), ("full_mission", FullMissionConfig))}
REGION_KEYS = list(EndRegionConfig.model_fields)

scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8))
values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=8)
keys_of = {name: st.one_of(st.sampled_from(keys), st.text(max_size=10))
           for name, keys in SECTION_KEYS.items()}
sections = st.fixed_dictionaries({}, optional={
    name: st.dictionaries(keys_of[name], values, max_size=4) for name in SECTION_KEYS})
regions = st.lists(st.dictionaries(st.one_of(st.sampled_from(REGION_KEYS), st.text(max_size=8)),
                                   values, max_size=5), max_size=3)
documents = st.builds(lambda s, r, junk: {**s, **({"end_regions": r} if r is not None else {}),
                                          **junk},
                      sections, st.one_of(st.none(), regions, values),
                      st.dictionaries(st.text(max_size=6), values, max_size=2))


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(documents)
def test_random_documents_give_a_mission_or_a_mission_error(document):
    try:
        mission = validate(document)
    except MissionError as error:
        assert error.problems and all(isinstance(p, str) and p for p in error.problems)
    else:
        assert isinstance(mission, Mission)
        assert validate(tomllib.loads(render_mission(mission))) == mission


@settings(max_examples=200)
@given(st.text(max_size=200), st.lists(st.text(max_size=30), max_size=3))
def test_random_files_and_assignments_give_a_mission_or_a_mission_error(tmp_path_factory, text,
                                                                        assignments):
    path = tmp_path_factory.mktemp("m") / "m.toml"
    path.write_text(text, encoding="utf-8")
    try:
        load_mission(path, sets=assignments)
    except MissionError as error:
        assert error.problems


@settings(max_examples=150)
@given(st.sampled_from(render_mission(Mission()).splitlines()), st.integers(0, 40),
       st.sampled_from(["", "x", "=", "[", "]", "\"", "nan", "-1", "1e999", "[[", "{"]))
def test_damaged_default_files_give_a_mission_or_a_mission_error(tmp_path_factory, line, cut,
                                                                 insert):
    lines = render_mission(Mission()).splitlines()
    k = lines.index(line)
    lines[k] = line[:cut] + insert + line[cut:]
    path = tmp_path_factory.mktemp("m") / "m.toml"
    path.write_text("\n".join(lines))
    try:
        load_mission(path)
    except MissionError as error:
        assert error.problems


@pytest.mark.parametrize(("assignments", "fragment"), [
    # regression: an infinite size reached the synthetic layout check and raised OverflowError
    (["data.synthetic.width_m=inf"], "data.synthetic.width_m = inf: must be a finite number"),
    (["data.synthetic.width_m=1e999"], "data.synthetic.width_m = inf: must be a finite number"),
    (["data.synthetic.width_m=1e300", "data.synthetic.cell_size_m=1e-300"],
     "data.synthetic: the record would hold inf velocity values"),
    (["data.synthetic.duration_days=1e300", "data.synthetic.snapshot_interval_s=1e-300"],
     "data.synthetic: the record would hold inf velocity values"),
    (["data.synthetic.levels=100000000000"], "at most 2e+09 (8 GB as float32)"),
    (["planner.discount=nan"], "planner.discount = nan: must be a finite number"),
])
def test_non_finite_and_absurd_sizes_are_mission_errors(assignments, fragment):
    with pytest.raises(MissionError) as caught:
        load_mission(sets=assignments)
    assert any(fragment in problem for problem in caught.value.problems), caught.value.problems
