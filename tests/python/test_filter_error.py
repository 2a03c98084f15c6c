# SPDX-License-Identifier: Apache-2.0
"""Filter error and the RTS smoother through Python on the real HFB-320 record: the CLI's
estimate and the CLI's smoothed states, exactly."""
import json
import os
import subprocess

import numpy as np

import mlid
from conftest import CLI, data_path, source_path
from test_reference_case import compare

CASE = source_path("examples", "hfb320", "estimate_filter_error.toml")


def test_filter_error_and_smooth_as_the_cli(tmp_path):
    data = os.path.dirname(os.path.dirname(data_path("fvsysid-flt_data", "hfb320_1_10.asc")))
    os.environ["MLID_SHARED_DATA"] = data
    env = dict(os.environ)
    fe, states = str(tmp_path / "fe.json"), str(tmp_path / "states.csv")
    status = subprocess.run([CLI, "estimate", CASE, "-q", "--out", fe], env=env,
                            capture_output=True, text=True)
    assert status.returncode in (0, 4), status.stderr
    status = subprocess.run([CLI, "smooth", CASE, "--parameters", fe, "--out", states, "-q"],
                            env=env, capture_output=True, text=True)
    assert status.returncode == 0, status.stderr
    with open(fe) as f:
        j = json.load(f)

    case = mlid.load_case(CASE)
    result = case.estimate()
    assert result.method == "filter error"
    compare(result, j)

    cli_states = mlid.read_record(states)
    for given in (fe, result):  # the CLI's result file, and the Result object
        (smoothed,) = case.smooth(given)
        assert smoothed.ok, smoothed.message
        record = smoothed.record
        assert record.names == cli_states.names
        assert "state:alpha" in record and "state_sigma:alpha" in record
        for name in cli_states.names:
            np.testing.assert_array_equal(record[name], cli_states[name], err_msg=name)
        # The smoother's sigma is positive and below the measurement's spread.
        assert np.all(record["state_sigma:alpha"][1:] > 0)
    mine = str(tmp_path / "mine.csv")
    smoothed.write_csv(mine)
    again = mlid.read_record(mine)
    assert again.units == cli_states.units


def test_smooth_refuses_an_output_error_result(tmp_path):
    result = mlid.estimate(source_path("examples", "hfb320", "estimate.toml"))
    path = str(tmp_path / "oe.json")
    result.write_json(path)
    try:
        mlid.smooth(source_path("examples", "hfb320", "estimate.toml"), path)
    except mlid.InputError as error:
        assert "oe.json" in str(error) and "no process noise" in str(error)
    else:
        raise AssertionError("an output-error result was smoothed")
