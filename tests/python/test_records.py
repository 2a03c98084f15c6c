# SPDX-License-Identifier: Apache-2.0
"""Records read through Python: the library's readers, SI values and unit strings."""
import math

import numpy as np
import pytest

import mlid
from conftest import data_path, source_path


def test_csv_record_units_and_metadata():
    path = source_path("examples", "hfb320", "hfb320_3211.csv")
    r = mlid.read_record(path)
    assert r.num_samples == 601 and len(r) == 601
    assert r.names == ["de", "Fe", "V", "alpha", "theta", "q", "qdot", "ax", "az"]
    assert r.units["alpha"] == "rad" and r.units["q"] == "rad/s" and r.units["Fe"] == "N"
    assert r.sample_time == pytest.approx(0.1)
    # The values are the file's numbers (already SI), parsed exactly.
    raw = np.genfromtxt(path, delimiter=",", comments="#", skip_header=14)
    np.testing.assert_array_equal(r.time, raw[:, 0])
    np.testing.assert_array_equal(r["alpha"], raw[:, 4])
    assert r.metadata["noise_seed"] == "20261212"
    assert isinstance(r["V"], np.ndarray) and r["V"].dtype == np.float64
    assert "alpha" in r and "beta" not in r
    with pytest.raises(KeyError, match="no channel 'beta'.*'alpha'"):
        r["beta"]


def test_ascii_columns_converted_to_si():
    path = data_path("fvsysid-flt_data", "hfb320_1_10.asc")
    r = mlid.read_record(path, columns={"alpha": (6, "deg"), "q": {"column": 8, "unit": "deg/s"},
                                        "V": (5, "m/s"), "Fe": 4})
    raw = np.loadtxt(path)
    # A unit given in degrees is converted once, to radians; the SI unit says so.
    np.testing.assert_array_equal(r["alpha"], raw[:, 5] * (math.pi / 180.0))
    np.testing.assert_array_equal(r["q"], raw[:, 7] * (math.pi / 180.0))
    np.testing.assert_array_equal(r["V"], raw[:, 4])
    np.testing.assert_array_equal(r["Fe"], raw[:, 3])  # a bare column number: no unit
    assert {k: r.units[k] for k in ("alpha", "q", "V")} == {"alpha": "rad", "q": "rad/s",
                                                           "V": "m/s"}
    assert r.source_units["alpha"] == "deg" and r.source_units["q"] == "deg/s"
    assert r.channel("q").unit == "rad/s"
    np.testing.assert_array_equal(r.time, raw[:, 0])


def test_mat_record():
    path = data_path("fvsysid-flt_data", "fAttasElv1.mat")
    r = mlid.read_record(path, columns={"alpha": (13, "deg"), "q": (8, "deg/s"),
                                        "de": (22, "deg")})
    assert r.units == {"alpha": "rad", "q": "rad/s", "de": "rad"}
    assert r.num_samples > 100
    # The same channel read twice in other units agrees to rounding.
    d = mlid.read_record(path, columns={"alpha": (13, "")})
    np.testing.assert_allclose(r["alpha"], d["alpha"] * math.pi / 180.0, rtol=1e-15)


def test_split_at_time_jumps_gives_the_pieces():
    path = data_path("fvsysid-flt_data", "fAttasAilRud1.mat")
    with pytest.raises(mlid.InputError, match="jumps by 30.08 s"):
        mlid.read_record(path, columns={"p": (7, "deg/s")})
    pieces = mlid.read_records(path, columns={"p": (7, "deg/s")}, split_at_time_jumps=True)
    assert len(pieces) == 2
    assert pieces[0].time[-1] < pieces[1].time[0]


def test_case_records_and_segments():
    case = mlid.load_case(source_path("examples", "hfb320", "estimate.toml"))
    (record,) = case.records
    (segment,) = case.segments
    assert segment.measurements.shape == (601, 7)
    assert segment.inputs.shape == (601, 2)
    np.testing.assert_array_equal(segment.time, record.time)
    np.testing.assert_array_equal(segment.measurements[:, 1], record["alpha"])
    assert case.model.outputs == ["V", "alpha", "theta", "q", "qdot", "ax", "az"]
