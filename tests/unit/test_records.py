"""mav6.records.record: a frozen dataclass with a fast __init__, and nothing else different."""

from __future__ import annotations

import dataclasses

import pytest

from mav6.records import record


@record
class _Sample:
    time_us: int
    values: tuple[float, ...]
    name: str = "imu"
    tags: list[str] = dataclasses.field(default_factory=list)


@dataclasses.dataclass(frozen=True)
class _Reference:
    time_us: int
    values: tuple[float, ...]
    name: str = "imu"
    tags: list[str] = dataclasses.field(default_factory=list)


def test_a_record_is_built_as_the_frozen_dataclass_is():
    calls = (((1, (2.0,)), {}), ((1, (2.0,), "gps"), {}), ((), {"time_us": 3, "values": (), "tags": ["a"]}))
    for args, kwargs in calls:
        got, want = _Sample(*args, **kwargs), _Reference(*args, **kwargs)
        assert dataclasses.astuple(got) == dataclasses.astuple(want)
        assert repr(got).replace("_Sample", "_Reference") == repr(want)
    assert _Sample(1, ()) == _Sample(1, ()) and _Sample(1, ()) != _Sample(2, ())
    with pytest.raises(TypeError):
        hash(_Sample(1, ()))  # as the dataclass: a list field makes it unhashable
    assert _Sample(1, ()).tags is not _Sample(1, ()).tags  # a fresh default per instance
    assert dataclasses.replace(_Sample(1, ()), name="baro").name == "baro"


def test_a_record_stays_frozen_and_checks_its_arguments():
    s = _Sample(1, ())
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.time_us = 2
    with pytest.raises(TypeError):
        _Sample(1)  # a required field missing
    with pytest.raises(TypeError):
        _Sample(1, (), "x", [], "one too many")


def test_post_init_runs_and_unsupported_classes_keep_dataclass_init():
    seen = []

    @record
    class Checked:
        x: float

        def __post_init__(self):
            seen.append(self.x)

    Checked(2.5)
    assert seen == [2.5]

    @record
    class Derived:
        x: float
        y: float = dataclasses.field(init=False, default=0.0)

    assert "_rec_dict" not in Derived.__init__.__code__.co_varnames  # dataclass's own __init__
    assert Derived(1.0).y == 0.0
