# SPDX-License-Identifier: Apache-2.0
"""Models and cases defined in Python text (the model-file language), no file written."""
import os

import numpy as np
import pytest

import mlid
from conftest import source_path

HFB320 = source_path("examples", "models", "hfb320.toml")
EXAMPLE = source_path("examples", "hfb320")

# The shipped example's case without its [case] model line.
CASE_TEXT = """
[case]
name = "HFB-320 from Python text"

[options]
noise = "estimated-diagonal"
noise_determinant_tolerance = 1e-4
max_iterations = 50

[[records]]
file = "hfb320_3211.csv"
initial_state = "measured"
estimate_initial_state = true
"""

# A first-order pitch-rate model written here, not read from a file.
PITCH_TEXT = """
[parameters]
Mq = -1.0
Mde = -2.0

[states]
q = { initial = 0.0, free = false, unit = "rad/s" }

[inputs]
de = { channel = "de", unit = "rad" }

[dynamics]
q = "Mq * q + Mde * de"

[outputs]
q = "q"
"""


def test_model_from_text_is_the_model_file():
    with open(HFB320) as f:
        text = f.read()
    from_text = mlid.Model.from_text(text, name="hfb320 text")
    from_file = mlid.load_model(HFB320)
    assert from_text.source == "hfb320 text"
    assert from_text.states == from_file.states == ["V", "alpha", "theta", "q"]
    assert from_text.outputs == from_file.outputs
    assert [p.name for p in from_text.parameters] == [p.name for p in from_file.parameters]
    assert [p.value for p in from_text.parameters] == [p.value for p in from_file.parameters]


def test_case_with_the_model_as_text_estimates_as_the_files_do():
    with open(HFB320) as f:
        text = f.read()
    from_text = mlid.Case.from_text(CASE_TEXT, base_directory=EXAMPLE, model=text).estimate()
    from_file = mlid.load_case(os.path.join(EXAMPLE, "estimate.toml")).estimate()
    assert from_text.converged
    assert [p.value for p in from_text.parameters] == [p.value for p in from_file.parameters]
    assert ([p.cramer_rao_sigma for p in from_text.parameters]
            == [p.cramer_rao_sigma for p in from_file.parameters])
    # A Model object works as well as its text.
    model = mlid.Model.from_text(text)
    again = mlid.Case.from_text(CASE_TEXT, base_directory=EXAMPLE, model=model).estimate()
    assert [p.value for p in again.parameters] == [p.value for p in from_text.parameters]


def test_small_model_identifies_its_own_simulation(tmp_path):
    # Simulate the Python-text model on a doublet, write the record, estimate from a start
    # far off: the estimate comes back to the simulated values (no noise: to 1e-6).
    model = mlid.Model.from_text(PITCH_TEXT, name="pitch")
    assert model.states == ["q"] and model.inputs == ["de"]
    t = np.arange(0.0, 10.0, 0.05)
    de = np.where((t > 1) & (t < 2), 0.05, 0.0) - np.where((t > 2) & (t < 3), 0.05, 0.0)
    path = tmp_path / "doublet.csv"
    with open(path, "w") as f:
        f.write("time [s],de [rad],q [rad/s]\n")
        for ti, di in zip(t, de):
            f.write(f"{ti!r},{di!r},0\n")
    case_text = f"""
[case]
name = "pitch"
[parameters]
Mq = -1.2
Mde = -3.0
[options]
noise = "estimated-diagonal"
[[records]]
file = "{path.name}"
"""
    case = mlid.Case.from_text(case_text, base_directory=str(tmp_path), model=PITCH_TEXT)
    (sim,) = case.simulate()
    truth = case.parameters
    assert [p.value for p in truth] == [-1.2, -3.0]
    # Write the simulated q into the record, then estimate from other start values.
    with open(path, "w") as f:
        f.write("time [s],de [rad],q [rad/s]\n")
        for ti, di, qi in zip(t, de, sim["q"]):
            f.write(f"{ti!r},{di!r},{qi!r}\n")
    case = mlid.Case.from_text(case_text, base_directory=str(tmp_path), model=PITCH_TEXT)
    case.set_parameter("Mq", -0.5)
    case.set_parameter("Mde", -1.0)
    result = case.estimate()
    assert result["Mq"].start_value == -0.5
    assert result["Mq"].value == pytest.approx(-1.2, abs=1e-6)
    assert result["Mde"].value == pytest.approx(-3.0, abs=1e-6)
    # With the model given, [case] (name, method) may be left out.
    bare = mlid.Case.from_text(case_text.replace('[case]\nname = "pitch"\n', ""),
                               base_directory=str(tmp_path), model=PITCH_TEXT)
    assert bare.name == "" and bare.method == "output-error"
    assert [p.value for p in bare.parameters] == [-1.2, -3.0]


def test_model_text_errors_name_the_line():
    bad = PITCH_TEXT.replace('q = "Mq * q + Mde * de"', 'q = "Mq * q + Mxx * de"')
    with pytest.raises(mlid.InputError, match=r"pitch.*:\d+.*Mxx"):
        mlid.Model.from_text(bad, name="pitch")
    with pytest.raises(mlid.InputError, match="model"):
        # A case that names a model file and is given a model text too.
        mlid.Case.from_text('[case]\nmodel = "x.toml"\n', model=PITCH_TEXT)
