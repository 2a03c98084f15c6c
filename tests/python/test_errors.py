# SPDX-License-Identifier: Apache-2.0
"""Bad input gives mlid.InputError (a ValueError) with the library's message."""
import pytest

import mlid
from conftest import source_path


def test_missing_files_are_named():
    with pytest.raises(mlid.InputError, match="no/such/case.toml"):
        mlid.load_case("no/such/case.toml")
    with pytest.raises(mlid.InputError, match="no/such/model.toml"):
        mlid.load_model("no/such/model.toml")
    with pytest.raises(mlid.InputError, match="no/such/record.csv"):
        mlid.read_record("no/such/record.csv")
    with pytest.raises(ValueError):  # InputError is a ValueError
        mlid.load_derivative_set("no/such/set.toml")


def test_record_errors_name_file_and_channel(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("time [s],alpha [furlong]\n0,1\n0.1,2\n")
    with pytest.raises(mlid.InputError, match=r"bad.csv.*furlong"):
        mlid.read_record(str(path))
    with pytest.raises(mlid.InputError, match="format"):
        mlid.read_record(str(tmp_path / "record.xyz"))
    with pytest.raises(mlid.InputError, match=r"columns\['q'\]"):
        mlid.read_record(str(path), format="ascii", columns={"q": {"unit": "deg"}})


def test_case_errors_name_the_file_and_line(tmp_path):
    case = tmp_path / "case.toml"
    case.write_text('[case]\nmodel = "missing_model.toml"\n')
    with pytest.raises(mlid.InputError, match="missing_model.toml"):
        mlid.load_case(str(case))
    case.write_text('[case]\nmodle = "x.toml"\n')
    with pytest.raises(mlid.InputError, match=r"case.toml:2.*modle"):
        mlid.load_case(str(case))


def test_predict_with_an_unknown_parameter():
    case = mlid.load_case(source_path("examples", "hfb320", "estimate.toml"))
    with pytest.raises(mlid.InputError, match="'Cxx' is not in the model"):
        case.predict({"Cxx": 1.0})
    with pytest.raises(KeyError, match="Cxx"):
        case.predict()["Cxx"]


def test_unwritable_outputs(tmp_path):
    result = mlid.load_case(source_path("examples", "hfb320", "estimate.toml")).predict()
    with pytest.raises(mlid.InputError, match="no_such_folder"):
        result.write_mat(str(tmp_path / "no_such_folder" / "r.mat"))
    with pytest.raises(mlid.InputError, match="no_such_folder"):
        result.write_json(str(tmp_path / "no_such_folder" / "r.json"))
