# SPDX-License-Identifier: Apache-2.0
"""mlid: maximum-likelihood identification of aircraft from flight-test records.

The C++ library's readers, case files and estimators, with NumPy arrays in and out
(docs/python.md)::

    import mlid
    case = mlid.load_case("examples/hfb320/estimate.toml")
    result = case.estimate()
    for p in result.parameters:
        print(p.name, p.value, p.cramer_rao_sigma, p.unit)

Every quantity is in SI units and radians unless the model declares its own units (the
unit strings say which). Bad input raises mlid.InputError (a ValueError) with the
library's message, which names the file, line, key or channel.
"""
from ._mlid import (  # noqa: F401  (the public API)
    AeroDatabase,
    Case,
    Channel,
    DerivativeSet,
    Estimate,
    FlightCase,
    GapSummary,
    InputError,
    IterationRecord,
    Model,
    Parameter,
    Record,
    Result,
    Segment,
    SmoothedSegment,
    TimeHistory,
    __version__,
    aerodb,
    format_iteration,
    gap,
    load_derivative_set,
    load_estimate_result,
    load_flight_case,
    read_records,
    simulate_file,
)


def read_record(path, **options):
    """Read one record (CSV, headerless ASCII with columns=, .mat with columns=).

    options are those of read_records: format ("csv", "ascii", "mat"; by default from
    the file name), columns ({name: (column, unit)}, 1-based, for ASCII and .mat),
    time_column, time_unit, variable (.mat), skip_lines (ASCII), time_channel and
    separator (CSV), allow_missing_values. A record whose time axis jumps is an error
    here; read_records(path, split_at_time_jumps=True) returns its pieces.
    """
    return read_records(path, **options)[0]


def load_model(path):
    """A model file (TOML, docs/model-file.md) compiled once: a Model."""
    return Model.load(path)


def load_case(path):
    """A case file (TOML, docs/case-file.md) with its model and records: a Case."""
    return Case.load(path)


def _as_case(case):
    return case if isinstance(case, Case) else Case.load(str(case))


def estimate(case, callback=None):
    """mlid estimate CASE: a Case or a case-file path; a Result (see Case.estimate)."""
    return _as_case(case).estimate(callback=callback)


def predict(case, parameters=None):
    """mlid predict CASE [--parameters RESULT]: a Result (see Case.predict)."""
    return _as_case(case).predict(parameters=parameters)


def simulate(source, parameters=None, seed=-1, states=False):
    """mlid simulate: a Case or case file gives a list of Records (one per segment, on
    the recorded inputs); a flight file ([aircraft]) or a simulation file
    ([simulation]) gives one Record."""
    if isinstance(source, Case):
        return source.simulate(parameters=parameters, seed=seed, states=states)
    path = str(source)
    try:
        return simulate_file(path, parameters=parameters, seed=seed, states=states)
    except InputError as error:
        if "neither a flight file" not in str(error):
            raise
    return Case.load(path).simulate(parameters=parameters, seed=seed, states=states)


def _case_smooth(case, result):
    """mlid smooth CASE --parameters RESULT: the states of every segment from the extended
    Kalman filter and RTS smoother at a filter-error result (a JSON path or a Result of
    Case.estimate); a list of SmoothedSegment (each with .record, .ok, .write_csv)."""
    if isinstance(result, Result):
        import os
        import tempfile
        with tempfile.TemporaryDirectory() as folder:
            path = os.path.join(folder, "result.json")
            result.write_json(path)
            return case._smooth(path)
    return case._smooth(str(result))


Case.smooth = _case_smooth


def smooth(case, result):
    """mlid smooth: see Case.smooth; case is a Case or a case-file path."""
    return _as_case(case).smooth(result)


# --- pandas, when it is installed (it is optional) ----------------------------------------

def _pandas():
    try:
        import pandas
    except ImportError as error:  # pragma: no cover - depends on the machine
        raise ImportError("to_dataframe needs pandas (pip install pandas or "
                          "apt-get install python3-pandas); the arrays themselves "
                          "need only NumPy") from error
    return pandas


def _record_dataframe(record):
    """The record's channels as columns, indexed by time in s; units in .attrs."""
    pd = _pandas()
    frame = pd.DataFrame({name: record[name] for name in record.names},
                         index=pd.Index(record.time, name="time"))
    frame.attrs["units"] = dict(record.units)
    return frame


def _history_dataframe(history):
    """Columns "<output> measured", "<output> model", "<output> residual"."""
    pd = _pandas()
    columns = {}
    model = " predicted" if history.filter else " model"
    for i, name in enumerate(history.outputs):
        columns[name + " measured"] = history.measured[:, i]
        columns[name + model] = history.model[:, i]
        columns[name + " residual"] = history.residual[:, i]
    frame = pd.DataFrame(columns, index=pd.Index(history.time, name="time"))
    frame.attrs["units"] = dict(zip(history.outputs, history.output_units))
    frame.attrs["segment"] = history.segment
    return frame


def _result_dataframe(result):
    """One row per parameter: value, σ (Cramér-Rao and corrected), unit, free."""
    pd = _pandas()
    rows = [{"name": p.name, "value": p.value, "cramer_rao_sigma": p.cramer_rao_sigma,
             "corrected_sigma": p.corrected_sigma, "unit": p.unit, "free": p.free,
             "instrument": p.instrument} for p in result.parameters]
    return pd.DataFrame(rows).set_index("name")


Record.to_dataframe = _record_dataframe
TimeHistory.to_dataframe = _history_dataframe
Result.to_dataframe = _result_dataframe
