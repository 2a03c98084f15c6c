# SPDX-License-Identifier: Apache-2.0
"""The HFB-320 reference case and the shipped example through Python give the CLI's result
to the last bit: the same case file, the same library calls, compared exactly."""
import json
import math
import os
import subprocess

import numpy as np

import mlid
from conftest import data_path, source_path


def run_cli(cli, case, out, env=None):
    status = subprocess.run([cli, "estimate", case, "--out", out, "-q"], env=env,
                            capture_output=True, text=True)
    # 0 converged, 4 converged with warnings (the reference record's coloured residuals).
    assert status.returncode in (0, 4), status.stderr
    with open(out) as f:
        return json.load(f)


def same(a, b):
    """Bit-identical floats, None in the JSON for NaN."""
    if b is None:
        return math.isnan(a)
    return a == b


def compare(result, j):
    assert result.method == j["method"]
    assert result.iterations == j["iterations"]
    assert result.final_cost == j["final_cost"]
    # The JSON lists filter error's process noise F apart from θ; the summary has both.
    listed = j["parameters"] + j.get("process_noise", [])
    assert [p.name for p in result.parameters] == [p["name"] for p in listed]
    for p, q in zip(result.parameters, listed):
        assert p.value == q["value"], (p.name, p.value, q["value"])
        assert same(p.cramer_rao_sigma, q["std_dev"]), (p.name, p.cramer_rao_sigma, q["std_dev"])
        assert same(p.corrected_sigma, q["corrected_std_dev"]), p.name
        assert p.free == q["free"]
    for x, q in zip(result.initial_states, j["initial_states"]):
        assert (x.segment, x.name) == (q["segment"], q["name"])
        assert x.value == q["value"]
    assert result.free_labels == j["free_labels"]
    np.testing.assert_array_equal(result.covariance, np.array(j["covariance"]))
    np.testing.assert_array_equal(result.correlation, np.array(j["correlation"]))
    np.testing.assert_array_equal(result.noise_covariance, np.array(j["noise_covariance"]))


def test_reference_case_1_same_digits_as_cli(cli, tmp_path):
    data = os.path.dirname(data_path("fvsysid-flt_data", "hfb320_1_10.asc"))
    os.environ["MLID_SHARED_DATA"] = os.path.dirname(data)
    case = source_path("tests", "data", "hfb320_output_error.toml")
    j = run_cli(cli, case, str(tmp_path / "cli.json"), env=dict(os.environ))
    result = mlid.load_case(case).estimate()
    compare(result, j)
    # The published estimate, to the digits the C++ reference test scores (Cmq about -30).
    assert result.converged
    assert -40 < result["Cmq"].value < -20
    # The result JSON written from Python is the CLI's but for the provenance.
    mine = json.loads(result.to_json())
    for key in ("parameters", "covariance", "correlation", "noise_covariance", "fit"):
        assert mine[key] == j[key], key


def test_shipped_example_same_digits_as_cli(cli, tmp_path):
    case = source_path("examples", "hfb320", "estimate.toml")
    j = run_cli(cli, case, str(tmp_path / "cli.json"))
    result = mlid.estimate(case)
    compare(result, j)
    # The shipped record's truth lies within 4 Cramér-Rao sigma of each estimate.
    truth = mlid.read_record(source_path("examples", "hfb320", "hfb320_3211.csv")).metadata
    for p in result.parameters:
        t = float(truth["true " + p.name])
        assert abs(p.value - t) < 4 * p.cramer_rao_sigma, (p.name, p.value, t)
