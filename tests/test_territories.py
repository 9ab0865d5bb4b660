"""FenceModel's territories, overlap, sensing and coupling: normalisation and every bad value."""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from analytic.errors import ParameterError
from analytic.model import DEFAULT_FENCE, FenceModel, SectionModel
from fence_patrol.argtypes import coupling, overlap, sensing_profile, territories
from fence_patrol.cli import FLAG_OF_PARAMETER


def test_defaults_are_the_equal_sections() -> None:
    model = FenceModel(24, 3, 1, 12, 0.9)
    assert model.territories == ((0, 7), (8, 15), (16, 23))
    assert model.territory_lengths == (8, 8, 8)
    assert model.sensing == ((0, 0.9),) and model.sensing_profile == {0: 0.9}
    assert model.coupling == "coordinated" and model.is_partition
    assert model.section == SectionModel(8, 12, 1, 0.9) == model.robot_section(2)
    assert model == DEFAULT_FENCE and hash(model) == hash(DEFAULT_FENCE)
    assert FenceModel(4, 2).p_detect == 1.0 and type(FenceModel(4, 2).p_detect) is float
    # replace() passes every normalised field back: it must be accepted
    assert dataclasses.replace(model, tau=2).territories == model.territories


def test_overlap_and_explicit_territories() -> None:
    model = FenceModel(24, 3, overlap=2)
    assert model.territories == ((0, 9), (6, 17), (14, 23))
    assert model.territory_lengths == (10, 12, 10) and not model.is_partition
    with pytest.raises(ParameterError, match="differ in length") as err:
        _ = model.section_length
    assert err.value.parameter == "territories"
    assert model.robot_section(1).d == 12 and model.to_global(1, 0) == 6
    assert dataclasses.replace(model, penetration_time=3).territories == model.territories
    uneven = FenceModel(10, 3, territories=[(0, 3), (3, 6), (8, 9)])
    assert uneven.territories == ((0, 3), (3, 6), (8, 9))
    assert uneven.to_local(7 - 2) == (1, 2)
    assert FenceModel(6, 2, territories=((0, 2), (3, 5))).is_partition
    assert FenceModel(6, 1, overlap=3).territories == ((0, 5),)


def test_sensing_normalised() -> None:
    model = FenceModel(10, 2, sensing={1: 0.5, 0: 0.9, -1: 0.2, 3: 0.0})
    assert model.sensing == ((-1, 0.2), (0, 0.9), (1, 0.5))
    assert model.p_detect == 0.9 and not model.is_partition
    assert FenceModel(10, 2, sensing=[(1, 0.5)]).p_detect == 0.0
    assert FenceModel(10, 2, p_detect=0.9, sensing={0: 0.9, 1: 0.1}).p_detect == 0.9
    assert FenceModel(10, 2, sensing={0: 0.7}).is_partition
    again = dataclasses.replace(FenceModel(10, 2, sensing=[(1, 0.5)]), tau=2)
    assert again.sensing == ((1, 0.5),) and again.p_detect == 0.0
    assert FenceModel(4, 2, coupling="independent").coupling == "independent"


@pytest.mark.parametrize(("kwargs", "parameter", "pattern"), [
    ({"territories": [(0, 4), (5, 10)]}, "territories", r"territories\[1\].*leaves the fence"),
    ({"territories": [(3, 2), (4, 9)]}, "territories", r"territories\[0\] must have first <= last"),
    ({"territories": [(0, 9)]}, "territories", r"each of the num_robots=2 robots, got 1"),
    ({"territories": [(0, 4), (-1, 9)]}, "territories", r"territories\[1\] first.*-1"),
    ({"territories": [(0, 4), (5,)]}, "territories", r"territories\[1\] must be a pair"),
    ({"territories": "0-4"}, "territories", r"one \(first, last\) pair per robot"),
    ({"territories": [(0, 0), (1, 9)], "tau": 0}, "tau", r"^tau = 0 .*d=1"),
    ({"overlap": 6}, "overlap", r"overlap=6 makes a territory leave the fence"),
    ({"overlap": -1}, "overlap", r"^overlap .*-1"),
    ({"overlap": 1, "territories": [(0, 4), (5, 9)]}, "overlap", r"give one or the other"),
    ({"sensing": {0: 1.5}}, "sensing", r"sensing\[0\].*1\.5"),
    ({"sensing": {0.5: 0.5}}, "sensing", r"offsets must be integers, got 0\.5"),
    ({"sensing": {True: 0.5}}, "sensing", r"offsets must be integers, got True"),
    ({"sensing": {10: 0.5}}, "sensing", r"offset 10 is outside"),
    ({"sensing": {0: 0.0}}, "sensing", r"some offset a positive probability"),
    ({"sensing": "0:0.5"}, "sensing", r"must be a dict"),
    ({"sensing": [(0, 0.5), (0, 0.2)]}, "sensing", r"offset 0 twice"),
    ({"sensing": {0: 0.5}, "p_detect": 0.9}, "p_detect", r"p_detect=0\.9 disagrees.*0\.5"),
    ({"sensing": {1: 0.5}, "p_detect": 1.0}, "p_detect", r"p_detect=1\.0 disagrees.*0\.0"),
    ({"coupling": "shared"}, "coupling", r"coupling must be one of .*'shared'"),
    ({"topology": "ring", "overlap": 1}, "overlap", r"on the ring"),
    ({"topology": "ring", "territories": [(0, 3), (4, 9)]}, "territories", r"on the ring"),
])
def test_bad_values_name_their_parameter(kwargs: dict[str, object], parameter: str,
                                         pattern: str) -> None:
    with pytest.raises(ParameterError, match=pattern) as err:
        FenceModel(10, 2, **kwargs)  # type: ignore[arg-type]
    assert err.value.parameter == parameter
    assert parameter in FLAG_OF_PARAMETER or parameter in ("p_detect",)


def test_uneven_fence_needs_explicit_territories() -> None:
    with pytest.raises(ParameterError, match="divisible") as err:
        FenceModel(10, 3, overlap=1)
    assert err.value.parameter == "num_segments"
    with pytest.raises(ParameterError, match="no unique"):
        FenceModel(24, 3, overlap=1).to_local(8)
    with pytest.raises(ParameterError, match="lies in 0 territories"):
        FenceModel(10, 2, territories=[(0, 3), (5, 9)]).to_local(4)


def test_argtypes() -> None:
    assert territories("0-9,6-15, 12 - 23") == ((0, 9), (6, 15), (12, 23))
    assert sensing_profile("0:0.9,1:0.5,-1:0.2") == ((-1, 0.2), (0, 0.9), (1, 0.5))
    assert sensing_profile("+2:1") == ((2, 1.0),)
    assert coupling("independent") == "independent" and overlap("0") == 0
    for parse, text, pattern in [
            (territories, "0-9,x", r"FIRST-LAST .*got 'x' in '0-9,x'"),
            (territories, "5-3", r"FIRST <= LAST, got '5-3'"),
            (territories, "-1-3", r"FIRST-LAST"),
            (sensing_profile, "0:1.5", r"OFFSET:PROBABILITY .*got '0:1\.5'"),
            (sensing_profile, "0.5:0.5", r"OFFSET:PROBABILITY"),
            (sensing_profile, "0:nan", r"OFFSET:PROBABILITY"),
            (sensing_profile, "1:0.5,1:0.2", r"offset 1 given twice"),
            (coupling, "both", r"coordinated, independent, got 'both'"),
            (overlap, "-1", r">= 0, got '-1'")]:
        with pytest.raises(argparse.ArgumentTypeError, match=pattern):
            parse(text)
    for name in ("territories", "overlap", "sensing", "coupling"):
        assert FLAG_OF_PARAMETER[name] == "--" + name
