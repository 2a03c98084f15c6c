# SPDX-License-Identifier: Apache-2.0
"""predict and simulate through Python: the CLI's numbers, time histories as arrays, and a
pandas frame only when pandas is there."""
import json
import subprocess

import numpy as np
import pytest

import mlid
from conftest import CLI, source_path

EXAMPLE = source_path("examples", "hfb320")


@pytest.fixture(scope="module")
def estimate():
    return mlid.estimate(source_path("examples", "hfb320", "estimate.toml"))


def test_predict_held_out_record_as_the_cli(estimate, tmp_path):
    result_json = str(tmp_path / "result.json")
    estimate.write_json(result_json)
    predict_case = source_path("examples", "hfb320", "predict_doublet.toml")
    out = str(tmp_path / "predict.json")
    status = subprocess.run([CLI, "predict", predict_case, "--parameters", result_json,
                             "--out", out, "-q"], capture_output=True, text=True)
    assert status.returncode in (0, 4), status.stderr
    with open(out) as f:
        j = json.load(f)
    # From the JSON file, and from the Result object: the same prediction.
    for given in (result_json, estimate):
        p = mlid.predict(predict_case, parameters=given)
        assert p.method == "prediction"
        assert [x.value for x in p.parameters] == [x["value"] for x in j["parameters"]]
        assert p.final_cost == j["final_cost"]
        assert [f["rms_over_noise"] for f in json.loads(p.to_json())["segment_fit"]] == \
            [f["rms_over_noise"] for f in j["segment_fit"]]


def test_time_histories_are_measured_and_model(estimate):
    (h,) = estimate.time_histories
    assert h.outputs == estimate.outputs and h.segment == "hfb320_3211.csv"
    assert h.measured.shape == h.model.shape == (601, 7)
    np.testing.assert_array_equal(h.residual, h.measured - h.model)
    assert h.inputs == ["de", "Fe"] and h.input_values.shape == (601, 2)
    assert np.all(h.used == 1.0)
    # The fit is good: residual rms of alpha below 0.01 rad on this synthetic record.
    assert np.sqrt(np.mean(h.residual[:, 1] ** 2)) < 0.01


def test_simulate_file_reproduces_the_shipped_record():
    record = mlid.simulate(source_path("examples", "hfb320", "simulate.toml"))
    shipped = mlid.read_record(source_path("examples", "hfb320", "hfb320_3211.csv"))
    assert record.names == shipped.names
    for name in shipped.names:
        np.testing.assert_array_equal(record[name], shipped[name], err_msg=name)


def test_simulate_case_with_the_estimate(estimate):
    case = mlid.load_case(source_path("examples", "hfb320", "estimate.toml"))
    (sim,) = case.simulate(parameters=estimate)
    # The estimate's simulation on the recorded inputs is its model output.
    (h,) = estimate.time_histories
    np.testing.assert_allclose(sim["alpha"], h.model[:, 1], rtol=0, atol=1e-12)


def test_dataframes_need_pandas(estimate):
    try:
        import pandas  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="pandas"):
            estimate.to_dataframe()
        return
    frame = estimate.time_histories[0].to_dataframe()
    assert list(frame.columns[:3]) == ["V measured", "V model", "V residual"]
    assert estimate.to_dataframe().loc["Cmq", "value"] == estimate["Cmq"].value


def test_derivative_set_from_the_result(estimate, tmp_path):
    path = str(tmp_path / "result.json")
    estimate.write_json(path)
    dset, warnings = mlid.load_estimate_result(path)
    assert warnings == []
    terms = {t["derivative"]: t for t in dset.terms}
    # CD0 maps one to one; CDV is mapped onto tas_mps with the scale 1/V0
    # (hfb320_mapping.toml), and its sigma with it.
    assert terms["CD0"]["value"] == estimate["CD0"].value
    assert terms["CD0"]["sigma"] == estimate["CD0"].cramer_rao_sigma
    assert terms["CDtas"]["regressor"] == ["tas_mps"]
    assert terms["CDtas"]["value"] == pytest.approx(estimate["CDV"].value / 104.67, rel=1e-14)
    assert dict(dset.condition)["tas_mps"] == 106.023
