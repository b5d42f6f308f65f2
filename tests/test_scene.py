"""Scene loading: validation errors name the entry, overrides work like the file."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rvegen.errors import SceneError
from rvegen.scene import apply_overrides, load_scene, parse_scene


def _raw(**changes):
    raw = {"container": {"size": [20.0, 20.0, 50.0], "periodic": [True, True, False]},
           "population": [{"name": "large", "radius": 2.0, "number_fraction": 0.5},
                          {"name": "small", "radius": 1.0, "number_fraction": 0.5}],
           "packing": {"method": "drop", "trials": 4, "seed": 7}}
    for key, value in changes.items():
        table, entry = key.split("__")
        raw[table][entry] = value
    return raw


def test_example_scene_loads(examples):
    scene = load_scene(examples / "powder_bed.toml")
    assert scene.container.size == (20.0, 20.0, 50.0)
    assert scene.packing.trials == 4 and scene.packing.rolling == "exact"
    assert scene.population_names == ["large", "small"]
    assert sum(p.number_fraction for p in scene.populations) == pytest.approx(1.0)


@pytest.mark.parametrize("changes,entry", [
    ({"packing__trials": 0}, "packing.trials"),
    ({"packing__trials": 2.5}, "packing.trials"),
    ({"packing__rolling": "smooth"}, "packing.rolling"),
    ({"packing__method": "rain"}, "packing.method"),
    ({"packing__step_angle": 0.01}, "packing.step_angle"),
    ({"packing__trails": 3}, "packing.trails"),
    ({"container__size": [20.0, 20.0]}, "container.size"),
    ({"container__size": [20.0, -1.0, 5.0]}, "container.size"),
    ({"container__size": [6.0, 6.0, 50.0]}, "container.size"),
    ({"container__periodic": [False, False, False]}, "container.periodic"),
    ({"container__periodic": "yes"}, "container.periodic"),
])
def test_bad_entries_are_named(changes, entry):
    with pytest.raises(SceneError) as info:
        parse_scene(_raw(**changes))
    assert info.value.entry == entry
    assert f"'{entry}'" in str(info.value) and "expected" in str(info.value)


@pytest.mark.parametrize("radius,entry", [
    (-1.0, "population.0.radius"),
    ("two", "population.0.radius"),
    ({"distribution": "weibull"}, "population.0.radius.distribution"),
    ({"distribution": "normal", "mean": 1.0}, "population.0.radius.sigma"),
    ({"distribution": "normal", "mean": 1.0, "sigma": 0.5}, "population.0.radius.min"),
    ({"distribution": "lognormal", "d10": 3.0, "d50": 2.0, "d90": 4.0},
     "population.0.radius.d10"),
    ({"distribution": "lognormal", "mean": 1.0, "sigma": 0.1, "min": 2.0, "max": 1.0},
     "population.0.radius.max"),
    ({"distribution": "normal", "d10": 1.0, "d50": 2.0, "d90": 3.0, "basis": "volume",
      "min": 0.1}, "population.0.radius.basis"),
])
def test_bad_size_distributions_are_named(radius, entry):
    raw = _raw()
    raw["population"][0]["radius"] = radius
    with pytest.raises(SceneError) as info:
        parse_scene(raw)
    assert info.value.entry == entry


def test_mixture_needs_every_fraction_and_unique_names():
    raw = _raw()
    del raw["population"][1]["number_fraction"]
    with pytest.raises(SceneError, match="population.1.number_fraction"):
        parse_scene(raw)
    raw = _raw()
    raw["population"][1]["name"] = "large"
    with pytest.raises(SceneError, match="population.1.name"):
        parse_scene(raw)


def test_fractions_are_weights():
    raw = _raw()
    raw["population"][0]["number_fraction"] = 4
    raw["population"][1]["number_fraction"] = 6
    scene = parse_scene(raw)
    assert [p.number_fraction for p in scene.populations] == pytest.approx([0.4, 0.6])


def test_tables_of_later_versions_are_refused_clearly():
    raw = _raw()
    raw["report"] = {}
    assert parse_scene(raw).report
    raw["report"] = {"style": "dark"}
    with pytest.raises(SceneError, match="'report.style'"):
        parse_scene(raw)
    raw = _raw()
    raw["mesh"] = {"size": 0.3, "contacts": "neck"}
    assert parse_scene(raw).mesh.contacts == "neck"
    raw["mesh"]["gap"] = 0.1
    with pytest.raises(SceneError, match="'mesh.gap'"):
        parse_scene(raw)
    raw = _raw()
    raw["meshing"] = {}
    with pytest.raises(SceneError, match="unknown table"):
        parse_scene(raw)


def test_overrides_are_toml_values_with_bare_words():
    raw = apply_overrides(_raw(), ["packing.trials=2", "packing.rolling=step",
                                   "packing.step_angle=1e-3", "population.1.radius=0.5",
                                   "container.size=[30.0, 30.0, 40.0]"])
    scene = parse_scene(raw)
    assert scene.packing.trials == 2 and scene.packing.rolling == "step"
    assert scene.packing.step_angle == 1e-3
    assert scene.populations[1].radius.loc == 0.5
    assert scene.container.size == (30.0, 30.0, 40.0)


@pytest.mark.parametrize("override,entry", [
    ("packing.trials", "packing.trials"),
    ("population.5.radius=1", "population.5"),
    ("trials=3", "trials"),
])
def test_bad_overrides_are_named(override, entry):
    with pytest.raises(SceneError) as info:
        apply_overrides(_raw(), [override])
    assert info.value.entry == entry


def test_diameter_and_quantiles(tmp_path):
    raw = _raw()
    raw["population"] = [{"diameter": {"distribution": "lognormal", "d10": 20.0, "d50": 30.0,
                                       "d90": 45.0}}]
    raw["container"]["size"] = [1000.0, 1000.0, 1000.0]
    scene = parse_scene(raw)
    law = scene.populations[0].radius
    radii = law.sample(np.random.default_rng(0), 200_000)
    # quantiles of the fitted law, in radius (half the diameters)
    assert np.quantile(radii, 0.5) == pytest.approx(15.0 * math.exp(0.0), rel=0.03)
    assert np.quantile(radii, [0.1, 0.9]) == pytest.approx([10.0, 22.5], rel=0.05)
    path = tmp_path / "scene.toml"
    path.write_text("[container]\nsize = [1, 1]\n")
    with pytest.raises(SceneError, match="container.size"):
        load_scene(path)


def test_unreadable_scene_files(tmp_path):
    with pytest.raises(SceneError, match="readable"):
        load_scene(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[container\n")
    with pytest.raises(SceneError, match="valid TOML"):
        load_scene(bad)


def test_counts_for_every_population_or_none():
    raw = _raw()
    for population, count in zip(raw["population"], (30, 50)):
        del population["number_fraction"]
        population["count"] = count
    scene = parse_scene(raw)
    assert [p.count for p in scene.populations] == [30, 50]
    assert [p.number_fraction for p in scene.populations] == pytest.approx([0.375, 0.625])
    del raw["population"][1]["count"]
    with pytest.raises(SceneError, match="population.1.count"):
        parse_scene(raw)
    with pytest.raises(SceneError, match="population.0.count"):
        parse_scene(apply_overrides(_raw(), ["population.0.count=9"]))


@pytest.mark.parametrize("analysis,entry", [
    ({"core_margin": 25.0}, "analysis.core_margin"),
    ({"pdf_r_max": 4.0, "pdf_dr": 5.0}, "analysis.pdf_dr"),
    ({"contact_tolerance": -1.0}, "analysis.contact_tolerance"),
    ({"bins": 3}, "analysis.bins"),
])
def test_bad_analysis_entries_are_named(analysis, entry):
    raw = _raw()
    raw["analysis"] = analysis
    with pytest.raises(SceneError) as info:
        parse_scene(raw)
    assert info.value.entry == entry


def test_a_whole_table_can_be_set():
    raw = apply_overrides(_raw(), ["report={}", 'mesh={contacts = "gap"}'])
    scene = parse_scene(raw)
    assert scene.report and scene.mesh.contacts == "gap"
