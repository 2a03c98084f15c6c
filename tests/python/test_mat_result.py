# SPDX-License-Identifier: Apache-2.0
"""The .mat result (mlid estimate --mat, Result.write_mat) read back with SciPy's loadmat:
the same numbers as the result JSON and the time-histories CSV."""
import json
import math
import subprocess

import numpy as np
import pytest

import mlid
from conftest import CLI, source_path

scipy_io = pytest.importorskip("scipy.io")

CASE = source_path("examples", "hfb320", "estimate.toml")


def strings(cell):
    return [str(c[0]) if c.size else "" for c in np.asarray(cell).ravel()]


def nan_or(value):
    return math.nan if value is None else value


@pytest.fixture(scope="module")
def cli_files(tmp_path_factory):
    cli = CLI
    assert cli, "MLID_CLI must name the built mlid tool"
    folder = tmp_path_factory.mktemp("mat")
    out = {k: str(folder / n) for k, n in
           (("json", "r.json"), ("mat", "r.mat"), ("csv", "h.csv"))}
    status = subprocess.run([cli, "estimate", CASE, "-q", "--out", out["json"], "--mat",
                             out["mat"], "--time-histories", out["csv"]],
                            capture_output=True, text=True)
    assert status.returncode == 0, status.stderr
    return out


def test_cli_mat_holds_the_json_result(cli_files):
    m = scipy_io.loadmat(cli_files["mat"])
    with open(cli_files["json"]) as f:
        j = json.load(f)
    assert str(m["method"][0]) == "output error"
    assert bool(m["converged"][0, 0]) == j["converged"]
    assert strings(m["parameter_names"]) == [p["name"] for p in j["parameters"]]
    np.testing.assert_array_equal(m["parameter_values"].ravel(),
                                  [p["value"] for p in j["parameters"]])
    np.testing.assert_array_equal(m["parameter_cramer_rao_sigma"].ravel(),
                                  [nan_or(p["std_dev"]) for p in j["parameters"]])
    np.testing.assert_array_equal(m["parameter_corrected_sigma"].ravel(),
                                  [nan_or(p["corrected_std_dev"]) for p in j["parameters"]])
    np.testing.assert_array_equal(m["parameter_free"].ravel().astype(bool),
                                  [p["free"] for p in j["parameters"]])
    assert strings(m["free_labels"]) == j["free_labels"]
    np.testing.assert_array_equal(m["covariance"], np.array(j["covariance"]))
    np.testing.assert_array_equal(m["correlation"], np.array(j["correlation"]))
    np.testing.assert_array_equal(m["R"], np.array(j["noise_covariance"]))
    assert strings(m["output_names"]) == j["outputs"]
    assert strings(m["initial_state_names"]) == [x["name"] for x in j["initial_states"]]


def test_cli_mat_time_histories_are_the_csv(cli_files):
    m = scipy_io.loadmat(cli_files["mat"])
    h = m["time_histories_1"]
    columns = strings(m["time_history_columns"])
    assert columns[0] == "time [s]" and columns[1] == "V measured" and columns[8] == "V model"
    csv = np.genfromtxt(cli_files["csv"], delimiter=",", skip_header=1)
    ny = (h.shape[1] - 1) // 2
    assert ny == 7 and h.shape[0] == csv.shape[0] == 601
    np.testing.assert_array_equal(h[:, 0], csv[:, 1])
    for i in range(ny):
        np.testing.assert_array_equal(h[:, 1 + i], csv[:, 2 + 3 * i])        # measured
        np.testing.assert_array_equal(h[:, 1 + ny + i], csv[:, 3 + 3 * i])   # model
    assert strings(m["segment_names"]) == ["hfb320_3211.csv"]


def test_python_write_mat_is_the_clis(cli_files, tmp_path):
    result = mlid.estimate(CASE)
    path = str(tmp_path / "python.mat")
    result.write_mat(path)
    mine, theirs = scipy_io.loadmat(path), scipy_io.loadmat(cli_files["mat"])
    names = sorted(k for k in theirs if not k.startswith("__"))
    assert sorted(k for k in mine if not k.startswith("__")) == names
    for k in names:
        if mine[k].dtype == object:
            assert strings(mine[k]) == strings(theirs[k]), k
        else:
            np.testing.assert_array_equal(mine[k], theirs[k], err_msg=k)
    # And the arrays of the Result are those of the file.
    np.testing.assert_array_equal(mine["covariance"], result.covariance)
    h = result.time_histories[0]
    np.testing.assert_array_equal(mine["time_histories_1"][:, 1:8], h.measured)
    np.testing.assert_array_equal(mine["time_histories_1"][:, 8:], h.model)
